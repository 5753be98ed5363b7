"""The closed-loop studies: statistics, timing, simulated people, the robots' rules, the config and the CLI."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from legibml.cli import main
from legibml.datasets import Trajectory, TrajectoryDataset
from legibml.errors import ConfigError
from legibml.human import ShortestPathModel
from legibml.scene import Scene
from legibml.study import (
    ModelPeople,
    PersonVariation,
    RecordedPeople,
    Timing,
    bootstrap_mean,
    load_study_config,
    paired_difference,
)
from legibml.study import tabletop as h1
from legibml.study import warehouse as h3
from legibml.task import Task

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------------------- statistics
def test_bootstrap_interval_matches_the_normal_one_on_many_values() -> None:
    values = np.random.default_rng(0).normal(3.0, 2.0, 800)
    interval = bootstrap_mean(values, seed=1)
    half = 1.96 * values.std(ddof=1) / math.sqrt(values.size)
    assert interval.mean == pytest.approx(values.mean())
    assert interval.low == pytest.approx(values.mean() - half, abs=0.25 * half)
    assert interval.high == pytest.approx(values.mean() + half, abs=0.25 * half)
    assert interval.count == 800


def test_bootstrap_covers_the_true_mean_about_95_percent_of_the_time() -> None:
    rng = np.random.default_rng(2)
    covered = 0
    for trial in range(200):
        sample = rng.exponential(1.0, 60)
        interval = bootstrap_mean(sample, seed=trial, resamples=400)
        covered += interval.low <= 1.0 <= interval.high
    assert 0.88 <= covered / 200 <= 0.99


def test_paired_difference_cancels_what_the_pairs_share() -> None:
    rng = np.random.default_rng(3)
    person = rng.normal(0.0, 5.0, 300)  # large, shared by both conditions
    a, b = person + 0.3 + rng.normal(0, 0.1, 300), person + rng.normal(0, 0.1, 300)
    paired = paired_difference(a, b)
    assert paired.low > 0.25 and paired.high < 0.35
    unpaired_width = bootstrap_mean(a).high - bootstrap_mean(a).low
    assert paired.high - paired.low < unpaired_width / 10


def test_statistics_refuse_bad_input() -> None:
    with pytest.raises(ValueError, match="no values"):
        bootstrap_mean([math.nan, math.nan])
    with pytest.raises(ValueError, match="same units"):
        paired_difference([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="level"):
        bootstrap_mean([1.0], level=1.5)


# --------------------------------------------------------------------------------------------------- timing
def _line(id_: str, group: str, length: float, duration: float, n: int = 21, bend: float = 0.0) -> Trajectory:
    s = np.linspace(0.0, 1.0, n)
    x = length * s
    y = bend * length * np.sin(math.pi * s)
    return Trajectory(id_, duration * s, np.stack([x, y], 1), "g", group)


def _dataset(trajectories: list[Trajectory]) -> TrajectoryDataset:
    return TrajectoryDataset("synthetic", tuple(trajectories), {"g": np.array([1.0, 0.0])}, "test frame", "tests")


def test_timing_walks_a_path_at_the_recordings_speed_and_rate() -> None:
    timing = Timing.from_dataset(_dataset([_line("a", "p", 2.0, 4.0), _line("b", "p", 1.0, 2.0, n=11)]))
    assert timing.speed == pytest.approx(0.5)
    assert timing.rate == pytest.approx(0.2)
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    t, points = timing.stream(path, speed_factor=2.0)
    assert t[-1] == pytest.approx(2.0)  # 2 m at 1 m/s
    np.testing.assert_allclose(np.diff(t)[:-1], 0.2)
    np.testing.assert_allclose(points[-1], path[-1])
    np.testing.assert_allclose(points[0], path[0])
    progress = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    assert (np.diff(progress) >= -1e-12).all()


def test_person_variation_is_the_spread_of_people_not_of_trajectories() -> None:
    speeds = [0.5, 1.0, 2.0]
    trajectories = [_line(f"{p}-{k}", f"p{p}", 2.0, 2.0 / v, bend=0.1) for p, v in enumerate(speeds) for k in range(3)]
    trajectories.append(_line("lonely", "alone", 2.0, 0.1))  # a group of one counts as no person
    variation = PersonVariation.from_dataset(_dataset(trajectories))
    assert variation.people == 3
    assert variation.speed_sd == pytest.approx(np.std(np.log(speeds), ddof=1))
    assert variation.spread_sd == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="two or more"):
        PersonVariation.from_dataset(_dataset(trajectories[:3]))


# --------------------------------------------------------------------------------------------------- people
def _free_scene(barrier: bool = False) -> Scene:
    data = {
        "workspace": {"bounds": [[0.0, 0.0], [4.0, 3.0]], "start": [0.5, 1.5]},
        "items": [{"id": "a", "position": [3.5, 1.5], "size": [0.1, 0.1]},
                  {"id": "b", "position": [3.5, 2.5], "size": [0.1, 0.1]}],
        "task": {"subtasks": ["a", "b"], "precedence": []},
        "human": {"clearance": 0.05},
    }
    if barrier:
        data["barriers"] = [{"center": [2.0, 1.5], "size": [1.0, 0.05], "angle": 90.0}]
    return Scene.from_dict(data)


def test_a_recording_is_carried_onto_the_layout_with_its_bend_scaled_by_the_chords() -> None:
    recording = _line("r", "p", 1.0, 2.0, n=41, bend=0.1)  # bends 0.1 m to the left of a 1 m chord
    people = RecordedPeople([recording], np.zeros((1, 1), dtype=int), clearance=0.05)
    scene = _free_scene()
    bases = people.bases(scene)
    t, points = people.stream(scene, bases, goal=0, episode=0, step=0)
    np.testing.assert_allclose(points[0], [0.5, 1.5], atol=1e-12)
    np.testing.assert_allclose(points[-1], [3.5, 1.5], atol=1e-12)
    assert points[:, 1].max() - 1.5 == pytest.approx(0.3, abs=1e-3)  # the 3 m chord: three times the bend
    assert t[-1] == pytest.approx(6.0)  # its timing stretched with it, resampled at its own rate
    np.testing.assert_allclose(np.diff(t), 0.05, atol=1e-9)


def test_a_carried_recording_never_crosses_an_obstacle() -> None:
    recording = _line("r", "p", 1.0, 2.0, n=41, bend=-0.4)  # a big bend to the right
    people = RecordedPeople([recording], np.zeros((1, 1), dtype=int), clearance=0.05)
    scene = _free_scene(barrier=True)
    bases = people.bases(scene)
    _, points = people.stream(scene, bases, goal=0, episode=0, step=0)
    import shapely

    for polygon in scene.obstacle_shapes(0.05):
        assert not shapely.contains_xy(polygon, points[:, 0], points[:, 1]).any()
    low, high = scene.bounds
    assert (points >= low - 1e-9).all() and (points <= high + 1e-9).all()


def test_model_people_draw_about_the_optimum_by_their_spread() -> None:
    scene = _free_scene()
    model = ShortestPathModel(0.05, spread=0.2)
    timing = Timing.from_dataset(_dataset([_line("a", "p", 2.0, 2.0)]))
    still = ModelPeople(model, timing, np.ones(3), np.zeros(3), steps=2, seed=0).draws(scene)
    moved = ModelPeople(model, timing, np.ones(3), np.ones(3), steps=2, seed=0).draws(scene)
    again = ModelPeople(model, timing, np.ones(3), np.ones(3), steps=2, seed=0).draws(scene)
    assert still.shape[:2] == (2, 6)
    np.testing.assert_allclose(still[0, :, :, 1], 1.5, atol=1e-9)  # on the straight path to a, without spread
    np.testing.assert_allclose(still[1, :, -1], np.broadcast_to([3.5, 2.5], (6, 2)), atol=1e-9)
    np.testing.assert_array_equal(moved, again)  # the same seed, the same people
    assert np.abs(moved - still).max() > 0.05


# ------------------------------------------------------------------------------------- the robots' rules
@dataclass
class _Belief:
    committed: str | None
    most_likely: str | None


class _Scripted:
    """A stand-in predictor: commits to scripted goals at scripted fractions of each reach."""

    dim = 2

    def __init__(self, script: list[list[tuple[float, str | None]]]) -> None:
        self.script = script
        self.reach = -1
        self.duration = 1.0
        self.completed: list[str] = []

    def restart_task(self) -> None:
        self.completed.clear()

    def new_person(self) -> None:
        self.people = getattr(self, "people", 0) + 1

    def reset(self, start: np.ndarray, t: float) -> None:
        self.reach += 1
        self.t0 = t

    def update(self, t: float, position: np.ndarray) -> _Belief:
        committed = None
        for at, goal in self.script[self.reach]:
            if t - self.t0 >= at - 1e-9:
                committed = goal
        return _Belief(committed, committed or "x")

    def complete(self, goal: str) -> None:
        self.completed.append(goal)


def _stream(duration: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, duration, 11)
    return t, np.stack([t, t], 1)


def test_a_correct_commitment_starts_the_robot_early() -> None:
    task = Task(["a", "b", "c"], [])
    script = [[(0.3, "a")], [(0.5, "c")]]
    predictor = _Scripted(script)
    robot = h1.TurnTaking(pick_seconds=4.0, place_seconds=1.0)
    # the person takes a (first valid), the robot b (first valid after a), the person c
    episode = h1.run_episode(predictor, task, lambda step, goal: _stream(), np.zeros(3), robot)  # type: ignore[arg-type]
    assert [r.goal for r in episode.reaches] == ["a", "c"]
    assert predictor.completed == ["a", "b", "c"]
    first = episode.reaches[0]
    assert first.time_to_correct == pytest.approx(0.3) and first.fraction_at_correct == pytest.approx(0.3)
    # robot: starts at 0.3, done at 4.3; the person reaches c from 4.3 to 5.3 and places it by 6.3
    assert episode.task_time == pytest.approx(6.3)
    assert episode.robot_idle == pytest.approx(6.3 - 4.0)
    assert episode.both_moving == pytest.approx(1.7)  # the person's 0.3 to 2.0 beside the robot's motion
    assert episode.undone == 0


def test_a_wrong_commitment_is_undone_at_the_reach_end() -> None:
    task = Task(["a", "b", "c"], [["a", "c"]])  # c only after a
    predictor = _Scripted([[(0.2, "b")], []])
    robot = h1.TurnTaking(pick_seconds=4.0, place_seconds=1.0)
    # the person takes a; believing b, the robot picks a (the first valid after b); at the end (1.0) it undoes
    # 0.8 s of motion (back by 1.8), then picks b until 5.8
    episode = h1.run_episode(predictor, task, lambda step, goal: _stream(), np.zeros(3), robot)  # type: ignore[arg-type]
    first = episode.reaches[0]
    assert first.wrong_first and first.wrong_commitments == 1 and first.first_correct is None
    assert first.fraction_at_correct == 1.0 and first.time_to_correct == pytest.approx(1.0)
    assert episode.undone == 1
    assert predictor.completed[:2] == ["a", "b"]
    assert episode.task_time == pytest.approx(5.8 + 2.0)  # the person's last reach and placing after 5.8
    assert not episode.reaches[1].commitments


def test_no_commitment_starts_the_robot_when_the_reach_ends() -> None:
    task = Task(["a", "b"], [])
    predictor = _Scripted([[]])
    episode = h1.run_episode(predictor, task, lambda step, goal: _stream(2.0), np.zeros(2),  # type: ignore[arg-type]
                             h1.TurnTaking(3.0, 0.5))
    assert episode.task_time == pytest.approx(2.0 + 3.0)
    assert episode.robot_idle == pytest.approx(2.0)
    assert episode.both_moving == pytest.approx(0.5)  # the person's placing while the robot picks


def _warehouse_scene() -> Scene:
    return Scene.from_dict({
        "workspace": {"bounds": [[0.0, 0.0], [10.0, 6.0]], "start": [5.0, 0.5]},
        "items": [{"id": "a", "position": [1.0, 3.0], "size": [0.4, 0.4]},
                  {"id": "b", "position": [9.0, 3.0], "size": [0.4, 0.4]}],
        "obstacles": [{"polygon": [[4.0, 2.0], [6.0, 2.0], [6.0, 4.0], [4.0, 4.0]]}],
        "task": {"subtasks": ["a", "b"], "precedence": [["a", "b"]]},
        "human": {"clearance": 0.3},
    })


def test_the_inventory_robot_drives_round_obstacles_to_a_bin_the_worker_is_not_heading_to() -> None:
    scene = _warehouse_scene()
    robot = h3.InventoryRobot(scene, h3.RobotSettings(speed=1.0, radius=0.3, inspect_seconds=1.0, start=(5.0, 5.0)))
    robot.choose(excluded=0, now=0.0)
    assert robot.target == 1
    box = scene.obstacle_shapes(0.0)[0]
    import shapely

    for step in range(200):
        robot.advance(step * 0.1, 0.1, excluded=0)
        assert not shapely.contains_xy(box, *robot.position)
        if robot.inspected:
            break
    assert robot.inspected == {1}
    assert np.linalg.norm(robot.position - [9.0, 3.0]) < 1e-9


def test_replans_count_the_most_likely_bin_changing_and_near_collisions_are_counted() -> None:
    scene = _warehouse_scene()

    class Flipping(_Scripted):
        def update(self, t: float, position: np.ndarray) -> _Belief:
            guess = "a" if int(round(t / 0.1)) % 4 < 2 else "b"  # changes every 0.2 s
            return _Belief(None, guess)

    predictor = Flipping([[], []])

    def walk(trip: int, goal: int) -> tuple[np.ndarray, np.ndarray]:
        t = np.linspace(0.0, 1.0, 11)
        end = np.array([1.0, 3.0]) if goal == 0 else np.array([9.0, 3.0])
        return t, np.array([5.0, 0.5]) + t[:, None] * (end - [5.0, 0.5])

    settings_ = h3.RobotSettings(speed=0.5, radius=0.3, inspect_seconds=1.0, dwell_seconds=1.0, start=(3.0, 1.75))
    episode = h3.run_episode(predictor, scene.task, scene, walk, np.zeros(2), settings_)  # type: ignore[arg-type]
    assert [r.goal for r in episode.reaches] == ["a", "b"]
    assert episode.replans == [5, 5]  # a b b a a b b a a b at the ten updates: five changes
    assert episode.min_distances[0] < h3.NEAR  # the robot starts on the first walk
    assert episode.near_collisions >= 1
    assert math.isfinite(episode.robot_task_time)


# --------------------------------------------------------------------------------------------------- config
BASE = """
study = "warehouse"
search = "{search}"
models = ["shortest-path"]
episodes = 3
humans = ["recorded"]
[[conditions]]
name = "Baseline"
[people]
timing = "thor-magni"
recorded = "thor-magni"
"""


@pytest.mark.parametrize("extra, field", [
    ("[[conditions]]\nname = 'Baseline'\n", "conditions[1].name"),
    ("[[conditions]]\nname = 'Both Optimized'\nlayout = 'x.toml'\nbarriers = 2\n", "conditions[1]"),
    ("[[conditions]]\nname = 'Placement Optimized'\nmodel = 'shortest-path'\n", "conditions[1].model"),
    ("[[conditions]]\nname = 'Best Optimized'\n", "conditions[1].name"),
])
def test_bad_study_configs_name_the_field(tmp_path: Path, extra: str, field: str) -> None:
    path = tmp_path / "study.toml"
    path.write_text(BASE.format(search=ROOT / "search" / "warehouse.toml") + extra)
    with pytest.raises(ConfigError) as error:
        load_study_config(path)
    assert field in str(error.value) and str(path) in str(error.value)


def test_cross_people_need_both_models(tmp_path: Path) -> None:
    path = tmp_path / "study.toml"
    path.write_text(BASE.format(search=ROOT / "search" / "warehouse.toml").replace('["recorded"]', '["cross"]'))
    with pytest.raises(ConfigError, match="both models"):
        load_study_config(path)


def test_the_shipped_study_configs_load() -> None:
    for name in ("tabletop", "warehouse"):
        config = load_study_config(ROOT / "studies" / f"{name}.toml")
        assert config.study == name and config.episodes >= 200
        assert [c.name for c in config.conditions][0] == "Baseline"


# ------------------------------------------------------------------------------------------------------ CLI
def test_the_cli_runs_a_study_and_a_rerun_reuses_its_episodes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    barriers = Scene.from_file(ROOT / "search" / "scenes" / "warehouse.toml").to_dict()
    barriers["barriers"] = [{"center": [3.0, 2.0], "size": [1.5, 0.1], "angle": 0.0}]
    layout = tmp_path / "barriers.toml"
    Scene.from_dict(barriers, layout).save(layout)
    path = tmp_path / "study.toml"
    path.write_text(BASE.format(search=ROOT / "search" / "warehouse.toml")
                    + f"[[conditions]]\nname = 'Virtual Obstacle Optimized'\nlayout = '{layout}'\n")
    out = tmp_path / "out"
    assert main(["study", str(path), "--out", str(out), "--json", "--episodes", "3"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["study"] == "warehouse" and report["humans"] == "recorded" and report["episodes"] == 3
    assert [c["name"] for c in report["conditions"]] == ["Baseline", "Virtual Obstacle Optimized"]
    for entry in report["conditions"]:
        for key in ("replans_per_trip", "robot_task_time", "min_distance", "fraction_at_correct_commit"):
            assert entry[key]["low"] <= entry[key]["mean"] <= entry[key]["high"]
        assert 0 <= entry["near_collisions_per_trip"] <= 1
    difference = next(d for d in report["differences"] if d["metric"] == "replans_per_trip")
    cached = json.loads((out / "episodes" / "virtual-obstacle-optimized-shortest-path-recorded.json").read_text())
    base = json.loads((out / "episodes" / "baseline-shortest-path-recorded.json").read_text())
    assert difference["mean"] == pytest.approx(np.mean(np.subtract(cached["measures"]["replans_per_trip"],
                                                                   base["measures"]["replans_per_trip"])))
    assert {"report.json", "study.md", "commit.png", "replans.png"} <= {p.name for p in out.iterdir()}
    stamp = (out / "episodes" / "baseline-shortest-path-recorded.json").stat().st_mtime_ns
    assert main(["study", str(path), "--out", str(out), "--episodes", "3", "--quiet"]) == 0
    assert (out / "episodes" / "baseline-shortest-path-recorded.json").stat().st_mtime_ns == stamp
    printed = capsys.readouterr().out
    assert "people     recorded: 3 simulated people a row" in printed and "Virtual Obstacle Optimized" in printed


def test_the_cli_refuses_a_bad_study(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "study.toml"
    path.write_text("study = 'kitchen'\n")
    assert main(["study", str(path)]) == 2
    assert "study" in capsys.readouterr().err


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_nan=False), min_size=1, max_size=40))
def test_a_bootstrap_interval_holds_its_mean(values: list[float]) -> None:
    interval = bootstrap_mean(values, resamples=200)
    assert interval.low - 1e-9 <= interval.mean <= interval.high + 1e-9
    assert min(values) - 1e-9 <= interval.low and interval.high <= max(values) + 1e-9


def test_torch_is_untouched() -> None:  # the study's people draw with their own generator
    torch.manual_seed(5)
    expected = torch.rand(1)
    torch.manual_seed(5)
    ModelPeople(ShortestPathModel(0.05, spread=0.2), Timing.from_dataset(_dataset([_line("a", "p", 2.0, 2.0)])),
                np.ones(1), np.ones(1), steps=1, seed=0).draws(_free_scene())
    assert torch.rand(1) == expected


# ------------------------------------------------------------------------------------------------ the kit
def _session_lines() -> list[str]:
    """A tee'd predict session: two reaches, the first committed correctly at 0.2 s, the second wrongly."""
    lines = []

    def belief(t: float, committed: str | None, likely: str, reaching: bool = True) -> None:
        lines.append(json.dumps({"t": t, "position": [0, 0, 0]}))
        lines.append(json.dumps({"t": t, "probabilities": {}, "most_likely": likely, "confidence": 0.5,
                                 "committed": committed, "beta": 1.0, "reaching": reaching, "flags": [],
                                 "version": 1}))

    belief(0.0, None, "a", reaching=False)
    for k, t in enumerate([0.1, 0.2, 0.3, 0.5]):
        belief(t, "a" if k >= 1 else None, "a" if k >= 1 else "b")
    lines.append(json.dumps({"complete": "a"}))
    lines.append(json.dumps({"completed": "a", "goals": ["b"], "version": 1}))
    lines.append("")
    for t in [1.0, 1.1, 1.4]:
        belief(t, "b", "b")
    lines.append(json.dumps({"complete": "c"}))
    return lines


def test_the_kit_reads_a_sessions_reaches_from_json_lines() -> None:
    from legibml.study.logs import log_report, reaches_from_lines

    reaches = reaches_from_lines(_session_lines())
    assert [r.goal for r in reaches] == ["a", "c"]
    first, second = reaches
    assert first.duration == pytest.approx(0.4) and first.time_to_correct == pytest.approx(0.1)
    assert first.changes == 1 and not first.wrong_first
    assert second.wrong_first and second.fraction_at_correct == 1.0
    report = log_report(reaches, sessions=1)
    assert report["reaches"] == 2 and report["wrong_commit_rate"] == 0.5
    assert report["fraction_at_correct_commit"]["mean"] == pytest.approx((0.25 + 1.0) / 2)
    with pytest.raises(ConfigError, match="line 2"):
        reaches_from_lines(['{"t": 1}', "{not json"], "session.jsonl")
    with pytest.raises(ValueError, match="no complete reach"):
        log_report([], sessions=1)


def test_the_cli_reports_a_lab_session(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "session.jsonl"
    log.write_text("\n".join(_session_lines()) + "\n")
    assert main(["study", "--logs", str(log), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["sessions"] == 1 and report["reaches"] == 2
    assert main(["study", "--logs", str(tmp_path / "missing.jsonl")]) == 2
    assert "cannot read the log" in capsys.readouterr().err


def test_the_kit_streams_a_ros2_bag_through_the_predictor(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    pose_type, string_type = store.types["geometry_msgs/msg/PointStamped"], store.types["std_msgs/msg/String"]
    header, time_, point = (store.types[n] for n in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time",
                                                      "geometry_msgs/msg/Point"))
    scene_path = ROOT / "search" / "scenes" / "warehouse.toml"
    scene = Scene.from_file(scene_path)
    start, goal = scene.start, scene.item_positions[scene.item_ids.index("bin-A")]
    bag = tmp_path / "session"
    with Writer(bag, version=9) as writer:
        poses = writer.add_connection("/human/pose", pose_type.__msgtype__, typestore=store)
        goals = writer.add_connection("/task/done", string_type.__msgtype__, typestore=store)
        replans = writer.add_connection("/robot/replan", string_type.__msgtype__, typestore=store)
        for k in range(31):
            t = 1.0 + 0.4 * k
            at = start + (goal - start) * min(1.0, k / 25)
            stamp = time_(sec=int(t), nanosec=int(round((t % 1) * 1e9)))
            message = pose_type(header=header(stamp=stamp, frame_id="map"), point=point(x=at[0], y=at[1], z=0.0))
            writer.write(poses, int(t * 1e9), store.serialize_cdr(message, pose_type.__msgtype__))
            if k in (5, 9):
                writer.write(replans, int(t * 1e9) + 1, store.serialize_cdr(string_type(data="replan"),
                                                                            string_type.__msgtype__))
        writer.write(goals, int(13.5e9), store.serialize_cdr(string_type(data="bin-A"), string_type.__msgtype__))
    argv = ["study", "--logs", str(bag), "--topic", "/human/pose", "--goal-topic", "/task/done",
            "--replan-topic", "/robot/replan", "--model", "shortest-path", "--scene", str(scene_path), "--json"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["reaches"] == 1 and report["replans_per_trip"]["mean"] == 2
    assert report["fraction_at_correct_commit"]["mean"] < 1.0  # the walk to bin A commits before it ends
    assert main([*argv[:4], "/nope", *argv[5:]]) == 2
    assert "no topic '/nope'" in capsys.readouterr().err


def test_a_shortest_path_robot_predicts_at_the_beta_fitted_on_the_recordings() -> None:
    from legibml.study.study import Row, _predictor_beta

    path = ROOT / "studies" / "tabletop.toml"
    config = load_study_config(path)
    scene = Scene.from_file(ROOT / "search" / "scenes" / "tabletop.toml")
    card = json.loads((ROOT / "models" / "reaching.json").read_text())
    shortest = Row("Baseline", "shortest-path", Path("x"), scene)
    assert _predictor_beta(shortest, config, path) == card["evaluation"]["shortest_path_beta"]
    assert _predictor_beta(Row("Baseline", "../models/reaching.pt", Path("x"), scene), config, path) is None
    pinned = config.model_copy(update={"predictor": config.predictor.model_copy(update={"shortest_path_beta": 7.0})})
    assert _predictor_beta(shortest, pinned, path) == 7.0


def test_the_report_pairs_each_row_with_its_baseline_and_the_learned_with_the_shortest_path() -> None:
    from legibml.study.study import INTERVALS, RATES, Row, _report
    from legibml.study.timing import PersonVariation

    config = load_study_config(ROOT / "studies" / "warehouse.toml")
    scene = _warehouse_scene()
    rows = [Row(c, m, Path("x"), scene) for c in ("Baseline", "Virtual Obstacle Optimized")
            for m in ("../models/walking.pt", "shortest-path")]
    rng = np.random.default_rng(0)
    results = {row.slug: {k: rng.random(5).tolist() for k in INTERVALS["warehouse"] + RATES["warehouse"]}
               for row in rows}
    timing = Timing(np.linspace(0, 1, 101), 1.0, 0.4, "t")
    report = _report(config, "model", rows, results, 5, timing, PersonVariation(0.1, 0.2, 3, "v"))
    assert [(c["name"], c["model"]) for c in report["conditions"]] == [(r.condition, r.model) for r in rows]
    against = {(d["condition"], d["model"], d["against"], d["metric"]): d for d in report["differences"]}
    voo, base = rows[2].slug, rows[0].slug
    d = against["Virtual Obstacle Optimized", "../models/walking.pt", "Baseline", "replans_per_trip"]
    assert d["mean"] == pytest.approx(np.mean(np.subtract(results[voo]["replans_per_trip"],
                                                          results[base]["replans_per_trip"])))
    d = against["Virtual Obstacle Optimized", "../models/walking.pt", "shortest-path", "min_distance"]
    assert d["mean"] == pytest.approx(np.mean(np.subtract(results[voo]["min_distance"],
                                                          results[rows[3].slug]["min_distance"])))
    assert ("Baseline", "shortest-path", "Baseline", "replans_per_trip") not in against
