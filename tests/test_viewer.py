"""The viewer (legibml view): its content, its server on 127.0.0.1, the live feed, and the page in headless Chromium."""

from __future__ import annotations

import http.client
import json
import os
import shutil
import signal
import socket
import ssl
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from PIL import Image
from shapely.geometry import Polygon

from legibml.ar import ar_message
from legibml.cli import main
from legibml.errors import ConfigError
from legibml.predictor import GoalPredictor
from legibml.scene import Scene
from legibml.stream import handle
from legibml.viewer import (LiveFeed, ViewerServer, check_message, read_lines, static_file, subscription, tls_context,
                            view_content)

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "search" / "scenes"
CHROMIUM = shutil.which("chromium")
#: Headless Chromium draws WebGL with SwiftShader, its CPU renderer; root needs --no-sandbox.
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--hide-scrollbars", "--force-device-scale-factor=1", "--no-first-run", "--virtual-time-budget=5000"]
SIZE = (1280, 800)


def _serve(content: dict[str, Any], feed: LiveFeed | None = None,
           tls: ssl.SSLContext | None = None) -> tuple[ViewerServer, threading.Thread]:
    server = ViewerServer(content, feed=feed, tls=tls)
    thread = threading.Thread(target=server.serve_forever)
    thread.start()
    return server, thread


def _get(port: int, path: str) -> tuple[int, str, bytes]:
    """One GET on 127.0.0.1, the path sent exactly as given: status, content type, body."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path)
        response = conn.getresponse()
        return response.status, response.getheader("Content-Type", ""), response.read()
    finally:
        conn.close()


def _live(port: int, until: int, timeout: float = 30) -> dict[str, Any]:
    """Poll ``/api/live`` as the page does until the snapshot's ``seq`` reaches ``until``; returns that snapshot."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status, kind, body = _get(port, "/api/live")
        assert (status, kind) == (200, "application/json")
        snapshot = json.loads(body)
        if snapshot["seq"] >= until:
            return snapshot
        time.sleep(0.05)
    raise AssertionError(f"no snapshot with seq >= {until} within {timeout} s")


def _replies(scene: Scene) -> list[str]:
    """Real predictor replies: a reach towards red-square, its completion, and a bad line."""
    predictor = GoalPredictor.load("shortest-path", scene)
    requests = [{"reset": True, "start": [0.2, 0.04], "t": 0.0}, {"t": 0.1, "position": [0.17, 0.09]},
                {"t": 0.2, "position": [0.13, 0.15]}, {"complete": "red-square"}, {"t": 0.3, "position": [0.3, 0.1]},
                {"t": 0.25, "position": [0.3, 0.1]}]
    return [json.dumps(handle(predictor, json.dumps(r), k)) for k, r in enumerate(requests, 1)]


def _with_states(scene: Scene, schedule: list[tuple[list[str], list[list[list[float]]]]]) -> dict[str, Any]:
    """The scene's AR message with a per-state barrier schedule: (done, barrier polygons) per state."""
    message = ar_message(scene)
    colors = {"fill": "#00ffff", "edge": "#ff0000"}
    message["states"] = [{"done": done, "barriers": [{"polygon": p, "height": 0.15, "colors": colors}
                                                             for p in polygons]}
                         for done, polygons in schedule]
    return message


def _rectangle(center: tuple[float, float], size: tuple[float, float], angle: float) -> list[list[float]]:
    rect = shapely.affinity.rotate(shapely.box(-size[0] / 2, -size[1] / 2, size[0] / 2, size[1] / 2), angle)
    rect = shapely.affinity.translate(rect, *center)
    return [[float(x), float(y)] for x, y in shapely.geometry.polygon.orient(rect).exterior.coords[:-1]]


# ------------------------------------------------------------------ content


def test_states_paths_and_barriers_of_the_tabletop(tabletop_barriers: Scene) -> None:
    content = view_content(tabletop_barriers)
    assert content["message"] == ar_message(tabletop_barriers)  # the message as export writes it
    states = content["states"]
    # Turn-taking: the human chooses with 0, 2 and 4 cubes placed, as `legibml score` counts the states.
    assert len(states) == 7 and [len(s["done"]) for s in states] == [0, 2, 2, 2, 4, 4, 4]
    first = states[0]
    assert first["valid"] == ["red-square", "blue-circle", "yellow-square"] and first["start"] == [0.2, 0.04]
    assert first["barriers_from"] == "message" and len(first["barriers"]) == 2
    assert set(first["paths"]) == set(first["valid"])
    barriers = [Polygon(b["polygon"]) for b in first["barriers"]]
    for goal, path in first["paths"].items():
        assert path[0] == first["start"]
        assert path[-1] == pytest.approx(list(tabletop_barriers.item_positions[tabletop_barriers.item_ids.index(goal)]))
        line = shapely.LineString(path)
        assert not any(line.intersects(b) for b in barriers)  # around the barriers, not through
    assert len(first["paths"]["red-square"]) == 3  # it bends round the first barrier


def test_a_state_schedule_replaces_the_barriers_and_the_paths_follow_it(tabletop: Scene) -> None:
    wall = _rectangle((0.12, 0.16), (0.14, 0.02), 0.0)
    message = _with_states(tabletop, [([], [wall]), (["red-square", "blue-circle"], [])])
    states = view_content(tabletop, message)["states"]
    assert states[0]["barriers_from"] == "state" and states[0]["barriers"][0]["polygon"] == wall
    around = states[0]["paths"]["red-square"]
    assert len(around) > 2 and not shapely.LineString(around).intersects(Polygon(wall))
    later = next(s for s in states if s["done"] == ["red-square", "blue-circle"])
    assert later["barriers_from"] == "state" and later["barriers"] == []
    other = next(s for s in states if s["done"] == ["red-square", "yellow-square"])
    assert other["barriers_from"] == "message" and other["barriers"] == []


def test_a_learned_reaching_model_gives_3d_paths(tabletop: Scene) -> None:
    states = view_content(tabletop, model=str(ROOT / "models" / "reaching.pt"))["states"]
    path = states[0]["paths"]["red-square"]
    assert len(path) > 2 and all(len(p) == 3 for p in path)


@pytest.mark.parametrize("change, field", [
    (lambda m: m.update(version=2), "version"),
    (lambda m: m["frame"]["anchor"].update(points=[[0, 0]]), "frame.anchor.points[1]"),
    (lambda m: m["barriers"].append({"polygon": [[0, 0], [1, 1], [1, 0], [0, 1]], "height": 0.1,
                                              "colors": {"fill": "#00ffff", "edge": "#ff0000"}}),
     "barriers[2].polygon"),
    (lambda m: m["items"][0].update(position=[0.5, 0.1]), "items"),
    (lambda m: m.update(states=[{"done": ["nope"], "barriers": []}]), "states[0].done"),
    (lambda m: m.update(states=[{"done": ["red-circle"], "barriers": []}]), "states[0].done"),
    (lambda m: m.update(states=[{"done": [], "barriers": [{"polygon": [[0, 0]], "height": 1}]}]),
     "states[0].barriers[0].polygon"),
])
def test_a_malformed_message_is_refused_naming_the_field(tabletop_barriers: Scene, change: Any, field: str) -> None:
    message = ar_message(tabletop_barriers)
    change(message)
    with pytest.raises(ConfigError, match=r"^m\.json: " + field.replace("[", r"\[").replace("]", r"\]") + ": "):
        check_message(message, tabletop_barriers, "m.json")


# ------------------------------------------------------------------- server


def test_the_server_binds_to_localhost_and_serves_only_its_own_files(tabletop_barriers: Scene) -> None:
    server, thread = _serve(view_content(tabletop_barriers))
    try:
        assert server.server_address[0] == "127.0.0.1" and server.port > 0
        status, kind, body = _get(server.port, "/")
        assert status == 200 and kind.startswith("text/html") and b"viewer.js" in body
        for path in ["/viewer.js", "/vendor/three.module.js", "/vendor/three.core.js", "/vendor/ARButton.js"]:
            status, kind, _ = _get(server.port, path)
            assert (status, kind.split(";")[0]) == (200, "text/javascript"), path
        status, kind, body = _get(server.port, "/api/scene")
        assert status == 200 and kind == "application/json"
        assert json.loads(body)["live"] is False and len(json.loads(body)["states"]) == 7
        refused = ["/../server.py", "/vendor/../../server.py", "/%2e%2e/server.py", "/%2E%2E/%2E%2E/ar.py",
                   "/vendor/%2e%2e%2f%2e%2e%2fserver.py", "/..%2fserver.py", "/%2fetc%2fpasswd", "//etc/passwd",
                   "/etc/passwd", str(Path(__file__).resolve()), "/static/index.html", "/./index.html",
                   "/..%5cserver.py", "/index.html%00", "/vendor", "/vendor/", "/api/live", "/nothing"]
        for path in refused:
            assert _get(server.port, path)[0] == 404, path
    finally:
        server.close()
        thread.join(10)
    assert static_file("/vendor/VERSION") is not None and static_file("vendor/VERSION") is None


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed (it makes the test certificate)")
def test_the_server_speaks_https_with_a_certificate(tabletop: Scene, tmp_path: Path) -> None:
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(cert),
                    "-days", "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)
    with pytest.raises(ConfigError, match="cannot serve HTTPS with it and the key"):
        tls_context(cert, cert)  # a certificate is no key
    server, thread = _serve(view_content(tabletop), tls=tls_context(cert, key))
    stalled = socket.create_connection(("127.0.0.1", server.port))  # connects and says nothing
    try:
        assert server.url == f"https://127.0.0.1:{server.port}/"
        conn = http.client.HTTPSConnection("127.0.0.1", server.port, timeout=10,
                                           context=ssl.create_default_context(cafile=str(cert)))
        conn.request("GET", "/api/scene")
        response = conn.getresponse()
        assert response.status == 200 and len(json.loads(response.read())["states"]) == 7
        conn.close()
        with pytest.raises((http.client.RemoteDisconnected, ConnectionResetError)):
            _get(server.port, "/")  # plain HTTP is not answered
    finally:
        stalled.close()
        server.close()
        thread.join(10)


def test_a_malformed_scene_or_message_is_refused_before_serving(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text((SCENES / "tabletop.toml").read_text().replace('["red-square", "blue-square"]',
                                                                    '["red-square", "blue-square", "red-square"]'))
    assert main(["view", str(bad), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"legibml: error: {bad}: task.precedence") and err.count("\n") == 1 and "serving" not in err
    message = tmp_path / "m.json"
    message.write_text(json.dumps({**ar_message(Scene.from_file(SCENES / "tabletop.toml")), "bounds": [[0, 0]]}))
    assert main(["view", str(SCENES / "tabletop.toml"), "--message", str(message), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"legibml: error: {message}: bounds") and err.count("\n") == 1


# ---------------------------------------------------------------- live feed


def test_the_feed_keeps_the_latest_belief_and_the_subtasks_done(tabletop: Scene) -> None:
    feed = LiveFeed()
    replies = _replies(tabletop)
    for line in replies[:3]:
        feed.push(line)
    snapshot = feed.snapshot()
    assert snapshot["seq"] == 3 and snapshot["done"] == [] and snapshot["goals"] == ["red-square", "blue-circle",
                                                                                       "yellow-square"]
    assert snapshot["belief"] == {k: json.loads(replies[2])[k]
                                  for k in ("t", "probabilities", "most_likely", "confidence", "committed")}
    read_lines(feed, replies[3:] + ["not json\n", "\n"])
    snapshot = feed.snapshot()
    assert snapshot["done"] == ["red-square"] and "red-square" not in snapshot["goals"]
    assert set(snapshot["belief"]["probabilities"]) == set(snapshot["goals"])  # the belief after the completion
    assert snapshot["error"].startswith("not a JSON line") and snapshot["ended"] and snapshot["seq"] == 8  # 7 lines, the end


def test_view_reads_predictor_lines_on_stdin_serves_the_latest_and_exits_130_on_ctrl_c(tabletop: Scene) -> None:
    replies = _replies(tabletop)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "legibml", "view", str(SCENES / "tabletop.toml"), "--port", "0",
                             "--predict-from", "stdin"], stdin=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT)
    try:
        assert proc.stderr is not None and proc.stdin is not None
        lines = []
        while not lines or not lines[-1].startswith("serving"):
            lines.append(proc.stderr.readline())
            assert lines[-1], f"view ended early: {lines}"
        url = lines[-1].split()[1]
        assert url.startswith("http://127.0.0.1:") and "beliefs from stdin" in lines[-1]
        port = int(url.rstrip("/").rsplit(":", 1)[1])
        assert json.loads(_get(port, "/api/scene")[2])["live"] is True
        for line in replies[:3]:
            proc.stdin.write(line + "\n")
        proc.stdin.flush()
        snapshot = _live(port, 3)
        assert snapshot["belief"] == {k: json.loads(replies[2])[k]
                                      for k in ("t", "probabilities", "most_likely", "confidence", "committed")}
        for line in replies[3:]:
            proc.stdin.write(line + "\n")
        proc.stdin.flush()
        snapshot = _live(port, len(replies))
        assert snapshot["done"] == ["red-square"] and snapshot["error"].startswith("line 6: time must increase")
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 130
        rest = proc.stderr.read()
        assert rest.startswith("legibml: interrupted") and rest.count("\n") == 1
    finally:
        proc.kill()
        proc.wait()


def test_view_subscribes_to_a_predictor_on_zenoh_on_loopback(tabletop: Scene) -> None:
    zenoh = pytest.importorskip("zenoh")
    from legibml.stream import zenoh_config

    with socket.socket() as probe:  # a free loopback port
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    feed = LiveFeed()
    replies = _replies(tabletop)
    with zenoh.open(zenoh_config(listen=[endpoint])) as predictor_side, subscription(feed, "test", [endpoint]):
        publisher = predictor_side.declare_publisher("legibml/test/belief")
        deadline = time.monotonic() + 10
        while not publisher.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)  # the route to the viewer's subscriber is set up
        for line in replies:
            publisher.put(line)
        while feed.snapshot()["seq"] < len(replies) and time.monotonic() < deadline:
            time.sleep(0.02)
    snapshot = feed.snapshot()
    assert snapshot["seq"] == len(replies) and snapshot["done"] == ["red-square"]
    with pytest.raises(ConfigError, match="--connect: not a Zenoh endpoint"):
        with subscription(feed, "test", ["nowhere"]):
            pass


# ------------------------------------------------------------------ browser


def _artefacts(tmp_path: Path) -> Path:
    out = Path(os.environ.get("LEGIBML_ARTEFACTS") or tmp_path)
    out.mkdir(parents=True, exist_ok=True)
    return out


def _screenshot(url: str, out: Path) -> np.ndarray:
    """The page in headless Chromium at :data:`SIZE`, saved to ``out``: ``(H, W, 3)`` uint8."""
    with tempfile.TemporaryDirectory() as profile:
        run = subprocess.run([str(CHROMIUM), *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                              f"--window-size={SIZE[0]},{SIZE[1]}", f"--screenshot={out}", url],
                             capture_output=True, text=True, timeout=120)
    assert out.exists(), f"chromium wrote no screenshot (exit {run.returncode}): {run.stderr[-2000:]}"
    print(f"screenshot {out}")
    return np.asarray(Image.open(out).convert("RGB"))


def _top_view_pixels(polygon: list[list[float]], bounds: list[list[float]], shape: tuple[int, ...]) -> Polygon:
    """A workspace polygon in the pixels of the page's top view (``view=top``) of an image of ``shape``."""
    (x0, y0), (x1, y1) = bounds
    height, width = shape[:2]
    half = 0.55 * max(y1 - y0, (x1 - x0) * height / width)  # as viewer.js fits its orthographic camera
    scale = height / 2 / half
    return Polygon([(width / 2 + (x - (x0 + x1) / 2) * scale, height / 2 - (y - (y0 + y1) / 2) * scale)
                    for x, y in polygon])


def _cyan(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r < 120) & (g > 180) & (b > 180)


def _red(img: np.ndarray) -> np.ndarray:
    """Red, or red blended with the table by antialiasing (the outline is a line one pixel wide)."""
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r > 150) & (r - np.maximum(g, b) > 80)


def _inside(region: Polygon, mask: np.ndarray) -> tuple[int, int]:
    """How many pixels of ``region`` ``mask`` marks, and how many pixels it has."""
    x0, y0, x1, y1 = (int(v) for v in region.bounds)
    ys, xs = np.mgrid[y0: y1 + 1, x0: x1 + 1]
    within = shapely.contains_xy(region, xs + 0.5, ys + 0.5)
    return int(mask[y0: y1 + 1, x0: x1 + 1][within].sum()), int(within.sum())


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium; .ci/run installs it)")
@pytest.mark.parametrize("name, first, second", [
    ("tabletop", [((0.13, 0.17), (0.1, 0.02), 5.0), ((0.35, 0.16), (0.1, 0.02), 20.0)],
     [((0.52, 0.15), (0.12, 0.03), 80.0)]),
    ("warehouse", [((3.0, 2.0), (2.0, 0.3), 0.0)], [((9.0, 2.0), (2.0, 0.3), 30.0), ((10.5, 6.0), (1.5, 0.3), 90.0)]),
])
def test_the_page_draws_each_states_barriers_in_a_real_browser(name: str, first: list, second: list,
                                                               tmp_path: Path) -> None:
    """Cyan fills and red outlines where the state's barriers are, none where the other state's are.

    The state comes from the URL (``?state=K``, from 1) or from a predictor's stream that has completed its subtasks.
    """
    scene = Scene.from_file(SCENES / f"{name}.toml")
    later = view_content(scene)["states"][1]["done"]
    schedule = {0: [_rectangle(*r) for r in first], 1: [_rectangle(*r) for r in second]}
    content = view_content(scene, _with_states(scene, [([], schedule[0]), (later, schedule[1])]))
    k = next(i for i, s in enumerate(content["states"]) if s["done"] == later)
    predictor = GoalPredictor.load("shortest-path", scene)
    goal = scene.item_positions[scene.item_ids.index(content["states"][k]["valid"][0])]
    requests = [*({"complete": done} for done in later), {"reset": True, "start": scene.start.tolist(), "t": 0.0},
                {"t": 0.5, "position": (0.7 * scene.start + 0.3 * goal).tolist()}]
    feed = LiveFeed()
    for number, request in enumerate(requests, 1):
        feed.push(json.dumps(handle(predictor, json.dumps(request), number)))
    assert feed.snapshot()["belief"] is not None and feed.snapshot()["error"] is None
    out = _artefacts(tmp_path)
    shots = {}
    for live in (False, True):
        server, thread = _serve(content, feed if live else None)
        try:
            if live:
                _screenshot(server.url, out / f"viewer-{name}-live.png")  # the default view with the belief, to look at
                shots["live"] = _screenshot(f"{server.url}?view=top&hud=0", out / f"viewer-{name}-top-live.png")
            else:
                shots[0] = _screenshot(f"{server.url}?view=top&hud=0&state=1", out / f"viewer-{name}-top-state1.png")
                shots[1] = _screenshot(f"{server.url}?view=top&hud=0&state={k + 1}",
                                       out / f"viewer-{name}-top-state{k + 1}.png")
        finally:
            server.close()
            thread.join(10)
    bounds = content["message"]["bounds"]
    for key, img in shots.items():
        shown = 1 if key == "live" else key
        assert img.shape[:2] == (SIZE[1], SIZE[0])
        for which, polygons in schedule.items():
            for polygon in polygons:
                region = _top_view_pixels(polygon, bounds, img.shape)
                cyan, area = _inside(region.buffer(-3), _cyan(img))
                red, _ = _inside(region.exterior.buffer(2.5), _red(img))
                perimeter = region.length
                print(f"{name} {key}: barrier of state {which}: cyan {cyan}/{area} px, red {red} px "
                      f"along {perimeter:.0f} px of outline")
                if which == shown:
                    assert cyan > 0.9 * area and red > 0.8 * perimeter, (name, key, polygon, cyan, area, red)
                else:
                    assert cyan < 0.02 * area and red < 0.1 * perimeter, (name, key, polygon, cyan, area, red)
