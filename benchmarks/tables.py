"""The tables of ``benchmarks/RESULTS.md``, generated from the JSON the benchmark scripts write.

Each generated table sits between two markers in ``RESULTS.md``::

    <!-- table: NAME -->
    ...
    <!-- end table -->

and is rendered from ``benchmarks/results/*.json`` by the function of that
name below; the README's headline figures are generated the same way
(``README_TABLES``). A figure in prose sits between two markers of its own::

    <!-- fig: FILE KEY FORMAT -->VALUE<!-- /fig -->

rendered as ``format(value, FORMAT)`` of the value at ``KEY`` (dotted keys,
which may hold spaces and, where a key has them, dots; list indices as
numbers; and a last ``|min``, ``|max`` or ``|median`` over a list; a
``FORMAT`` ending in ``pt`` formats 100 × the value, percentage points) in ``benchmarks/results/FILE`` (:func:`figure`). Run after a benchmark
to refresh the tables and figures; ``--check`` exits with status 1 if any
differs from its JSON (the test suite runs it).

    python benchmarks/tables.py [--check]
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
DOCUMENT = HERE / "RESULTS.md"
README = HERE.parent / "README.md"

MARKER = re.compile(r"(<!-- table: (?P<name>[a-z0-9-]+) -->\n)(?P<body>.*?)(<!-- end table -->)", re.S)

FIGURE = re.compile(r"(<!-- fig: (?P<file>[\w.-]+\.json) (?P<key>[^>]+?) (?P<format>\S+) -->)(?P<value>[^<]*)(<!-- /fig -->)")

#: How a figure's key may end: a reduction of the list it names.
REDUCTIONS: dict[str, Callable[[list[float]], float]] = {"min": min, "max": max, "median": statistics.median}


def _load(name: str) -> Any:
    return json.loads((RESULTS / name).read_text())


def _num(value: float | None, digits: int = 3) -> str:
    """A figure as the tables print it: fixed digits, a true minus sign, ``—`` for none."""
    if value is None:
        return "—"
    return f"{value:.{digits}f}".replace("-", "−")


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _header(cells: list[str]) -> str:
    return _row(cells) + "\n" + _row(["---"] * len(cells))


def block_validation() -> str:
    """Accuracy, log P and ECE per block scheme, learned against the straight line; the better one in bold."""
    data = _load("block_validation.json")
    fractions = ("0.1", "0.2", "0.3", "0.4")
    lines = [_header(["scheme", "model", "n", *(f"acc {f}" for f in fractions), *(f"log P {f}" for f in fractions),
                      "ECE"])]
    for scheme, pair in data.items():
        models = {"straight line": pair["straight"], "learned": pair["learned"]}
        for label, entry in models.items():
            other = pair["learned"] if label == "straight line" else pair["straight"]
            cells = [scheme, label, str(entry["n"])]
            for key, better in (("accuracy", max), ("log_p", max)):
                for mine, theirs in zip(entry[key], other[key]):
                    text = _num(mine)
                    cells.append(f"**{text}**" if mine != theirs and better(mine, theirs) == mine else text)
            ece = _num(entry["ece"])
            cells.append(f"**{ece}**" if entry["ece"] < other["ece"] else ece)
            lines.append(_row(cells))
    return "\n".join(lines)


def block_intervals() -> str:
    """95 % paired bootstrap intervals of learned − straight line per block scheme (accuracy in points)."""
    data = _load("block_validation.json")
    fractions = ("0.1", "0.2", "0.3", "0.4")
    lines = [_header(["scheme", "units", "n", *(f"acc {f}" for f in fractions), *(f"log P {f}" for f in fractions),
                      "ECE"])]

    def span(lo: float, hi: float, scale: float = 1.0, digits: int = 3) -> str:
        return f"{_num(round(scale * lo, digits) + 0.0, digits)} to {_num(round(scale * hi, digits) + 0.0, digits)}"

    for scheme, entry in data.items():
        for key, units in (("difference", "walks"), ("difference_by_person", "people")):
            if key in entry:
                d = entry[key]
                lines.append(_row([scheme, units, str(entry["learned"]["n"]),
                                   *(span(lo, hi, 100.0, 1) for lo, hi in d["accuracy"]),
                                   *(span(lo, hi) for lo, hi in d["log_p"]), span(*d["ece"])]))
    return "\n".join(lines)


def calibration() -> str:
    """ECE of the most likely goal per fraction, learned against the straight line."""
    data = _load("calibration.json")
    lines = [_header(["", "trajectories", "learned", "straight line", "β learned / straight line"])]
    for domain, entry in data["domains"].items():
        learned, straight = entry["learned"], entry["straight line"]
        lines.append(_row([domain, str(entry["trajectories"]), " / ".join(_num(v) for v in learned["ece"]),
                           " / ".join(_num(v) for v in straight["ece"]),
                           f"{_num(learned['beta'], 2)} / {_num(straight['beta'], 2)}"]))
    return "\n".join(lines)


def recording_conditions() -> str:
    """Held-out accuracy (learned / straight line) and log P at 10 % when the recordings are transformed."""
    data = _load("recording_conditions.json")
    fractions = ("0.1", "0.2", "0.3", "0.4")
    lines = [_header(["domain", "recordings", "n", *(f"acc {f}" for f in fractions), "log P 0.1",
                      "outside domain"])]
    for domain, rows in data.items():
        for label, row in rows.items():
            learned, straight = row["learned"], row["straight"]
            cells = [domain, label, str(row["n"])]
            cells += [f"{_num(a)} / {_num(b)}" for a, b in zip(learned["accuracy"], straight["accuracy"])]
            cells += [f"{_num(learned['log_p'][0])} / {_num(straight['log_p'][0])}", str(learned["outside_domain"])]
            lines.append(_row(cells))
    return "\n".join(lines)


def predictor_replay() -> str:
    """The predictor's replay against ``legibml evaluate``: accuracy and mean log P per fraction."""
    data = _load("predictor.json")
    lines = [_header(["", "trajectories", "replay accuracy", "evaluate accuracy", "replay mean log P"])]
    for domain, entry in data["domains"].items():
        replay = entry["replay"]
        lines.append(_row([domain, str(replay["n"]), " / ".join(_num(r["accuracy"]) for r in replay["results"]),
                           " / ".join(_num(a) for a in entry["evaluate"]),
                           " / ".join(_num(r["mean_log_prob"]) for r in replay["results"])]))
    return "\n".join(lines)


def predictor_commitments(source: str = "predictor.json") -> str:
    """First commitments by threshold, per domain: correct / wrong / none and the median fraction at a correct one."""
    data = _load(source)
    domains = list(data["domains"])
    lines = [_header(["threshold", *(f"{d} correct / wrong / none, median fraction" for d in domains)])]
    sweeps = [data["domains"][d]["sweep"] for d in domains]
    for rows in zip(*sweeps):
        cells = [f"{rows[0]['threshold']:.2f}"]
        for r in rows:
            cells.append(f"{r['correct']} / {r['wrong']} / {r['none']}, {_num(r['median_fraction_at_correct_commit'], 2)}")
        lines.append(_row(cells))
    return "\n".join(lines)


def gradient_check(sources: tuple[str, ...] = ("gradient_check.json", "gradient_check_warehouse.json")) -> str:
    """Relative error and cosine of the search gradient against central differences, per job, layout and step."""
    rows = [r for source in sources for r in _load(source)["rows"] if "step" in r]
    steps = sorted({r["step"] for r in rows}, reverse=True)
    fields = ["relative_error", "cosine"]
    names = [*(f"relative error, h = {s:g}" for s in steps), *(f"cosine, h = {s:g}" for s in steps)]
    if any("relative_error_theil_sen" in r for r in rows):  # against Theil–Sen slopes of 11 values within ±h
        fields.append("relative_error_theil_sen")
        names += [f"relative error to the Theil–Sen slope, h = {s:g}" for s in steps]
    lines = [_header(["job", "model", "layout", *names])]
    keys = list(dict.fromkeys((r["job"], r["model"], r["layout"]) for r in rows))
    for job, model, layout in keys:
        by_step = {r["step"]: r for r in rows if (r["job"], r["model"], r["layout"]) == (job, model, layout)}
        cells = [job, model, layout]
        for field in fields:
            for s in steps:
                value = by_step.get(s, {}).get(field)
                cells.append("no dependence" if value is None and s in by_step else _num(value))
        lines.append(_row(cells))
    return "\n".join(lines)


def gradient_scan() -> str:
    """The smooth objective along one coordinate per layout: the jumps among equally spaced points."""
    rows = [r for r in _load("gradient_check.json")["rows"] + _load("gradient_check_warehouse.json")["rows"]
            if "scan" in r]
    lines = [_header(["job", "model", "layout", "coordinate", "gradient", "points", "spacing", "jumps",
                      "values span"])]
    for r in rows:
        line = r["scan"]
        lines.append(_row([r["job"], r["model"], r["layout"], str(line["coordinate"]), _num(line["gradient"], 3),
                           str(len(line["values"])), f"{line['spacing']:g}", str(line["jumps"]),
                           _num(line["range"], 3)]))
    return "\n".join(lines)


def threads() -> str:
    """One search batch's time at 1 and 2 torch threads, with the machine's load."""
    rows = _load("threads.json")
    lines = [_header(["torch threads", "seconds", "feasible layouts", "load (1 min)"])]
    for r in rows:
        lines.append(_row([str(r["threads"]), _num(r["seconds"], 2), str(r["feasible_layouts"]),
                           _num(r["load_1min"], 2)]))
    return "\n".join(lines)


def generator_agreement(source: str, model_iterations: int) -> str:
    """The learned objective at a few optimiser iterations against the converged reference, per iteration count."""
    data = _load(source)
    lines = [_header(["iterations", "layouts / s", "relative difference: median", "max", "layouts over 1 %",
                      "Spearman"])]
    lines.append(_row([f"{data['reference_iterations']:,} (reference)", _num(data["reference_layouts_per_second"], 1),
                       "0", "0", "0", "1"]))
    for r in data["rows"]:
        share = r["share_over_1_percent"]
        lines.append(_row([f"{r['iterations']}" + (" (the model's)" if r["iterations"] == model_iterations else ""),
                           _num(r["layouts_per_second"], 1), f"{r['median_relative_difference']:.1e}",
                           f"{r['max_relative_difference']:.1e}", f"{100 * share:.1f} %" if share else "0",
                           _num(r["spearman"], 4)]))
    return "\n".join(lines) + (f"\n\n{data['layouts']} layouts, {data['machine']}; load {data['load_1min']:.2f}.")


def per_state_barriers(sources: tuple[str, ...]) -> str:
    """Barriers per task state against one static set: medians over seeds per job and budget, and each seed's
    change of the objective; the better objective and the better mean accuracy in bold."""
    lines = [_header(["job", "budget (layouts)", "barriers", "objective (median)", "vs static",
                      "per seed vs static", "noisy-path accuracy 10 / 20 / 30 % (median)", "layouts scored",
                      "job s"])]
    for source in sources:
        data = _load(source)
        jobs = list(dict.fromkeys(r["job"] for r in data["rows"]))
        for job in jobs:
            runs = {c: sorted((r for r in data["rows"] if r["job"] == job and r["condition"] == c),
                              key=lambda r: r["seed"]) for c in ("static", "per state")}
            median = {c: {"objective": statistics.median(r["objective"] for r in rs),
                          "accuracy": [statistics.median(r["accuracy"][k] for r in rs)
                                       for k in range(len(data["fractions"]))],
                          "evaluations": statistics.median(r["evaluations"] for r in rs),
                          "seconds": statistics.median(r["seconds"] for r in rs)} for c, rs in runs.items()}
            best = max(median, key=lambda c: round(median[c]["objective"], 1))
            tie = round(median["static"]["objective"], 1) == round(median["per state"]["objective"], 1)
            sharper = max(median, key=lambda c: statistics.fmean(median[c]["accuracy"]))
            budget = f"{int(median['static']['evaluations']):,} (scale {data['scale']:g})"
            for condition, m in median.items():
                objective = f"{m['objective']:.1f}"
                accuracy = " / ".join(f"{a:.3f}" for a in m["accuracy"])
                change = per_seed = ""
                if condition == "per state":
                    change = f"{100 * (m['objective'] / median['static']['objective'] - 1):+.1f} %".replace("-", "−")
                    per_seed = " / ".join(f"{100 * (p['objective'] / q['objective'] - 1):+.1f}".replace("-", "−")
                                          for p, q in zip(runs["per state"], runs["static"])) + " %"
                lines.append(_row([job, budget, condition, objective if tie or condition != best else f"**{objective}**",
                                   change, per_seed, f"**{accuracy}**" if condition == sharper else accuracy,
                                   f"{int(m['evaluations']):,}", f"{m['seconds']:.0f}"]))
    return "\n".join(lines)


def endless_reach() -> str:
    """Median µs per stream line of one reach that never ends, over the lines before each count."""
    data = _load("endless_reach.json")
    lines = [_header(["lines of one reach", f"median µs per line (the last {data['window']:,})", "each run"])]
    lines += [_row([f"{r['lines']:,}", f"{r['median_us']:.0f}", " / ".join(f"{v:.0f}" for v in r["runs_us"])])
              for r in data["rows"]]
    return "\n".join(lines) + (f"\n\n{data['goals']} goals; {data['machine']}; median of {data['repeats']} runs; "
                                f"load {data['load_1min_start']:.2f} at the start, {data['load_1min_end']:.2f} at the end.")


def generator_speed() -> str:
    """Seconds of the learned walking model's ξ* for 512 triples, per case and torch thread count."""
    data = _load("generator_speed.json")
    runs = data["runs"]
    lines = [_header(["case"] + [f"{r['threads']} thread{'s' if r['threads'] > 1 else ''}" for r in runs])]
    cases = (("free_seconds", "free space, 512 (start, heading, goal) triples"),
             ("warehouse_seconds", "warehouse, 512 random layouts (two barriers anywhere), 1 start × 1 goal each"),
             ("shortest_path_seconds", "the same warehouse pairs, shortest-path model"))
    for key, case in cases:
        lines.append(_row([case] + [f"{r[key]:.3f} s" for r in runs]))
    where = ", ".join(part for part in data["machine"].split(", ") if not part.endswith("torch threads"))
    return "\n".join(lines) + (f"\n\n{data['model']}, {data['segments']} segments, {data['iterations']} L-BFGS "
                                f"iterations; {where}; median of "
                                f"{data['repeats']}; load {data['load_1min_start']:.2f} at the start, "
                                f"{data['load_1min_end']:.2f} at the end.")


def large_task() -> str:
    """The exact objective's dynamic programme on a 12-subtask task against the literal enumeration."""
    data = _load("large_task.json")
    lines = [_header(["start mode", "valid orderings", "state groups", "DP objective s (median)",
                      "literal enumeration s (extrapolated)"])]
    for r in data["modes"]:
        lines.append(_row([r["start_mode"], f"{r['orderings']:,}", str(r["state_groups"]), _num(r["dp_seconds"]),
                           f"~{r['literal_seconds_extrapolated']:,.0f} (from {r['reference_orderings']} orderings)"]))
    return "\n".join(lines) + f"\n\n{data['machine']}; median of {data['repeats']}; load {data['load_1min']:.2f}."


def first_run() -> str:
    """A newcomer's first commands on an empty numba cache and on a warm one, fresh processes."""
    d = _load("first_run.json")
    after = d["after_compile"]

    def then(key: str, seconds: str, digits: int) -> str:
        if key not in after:
            return "—"
        return _num(after[key][seconds], digits) + (" (compiled)" if after[key]["compiled"] else "")

    lines = [_header(["command", "empty cache, s", "warm cache, s", "after `legibml compile`, s",
                      "compiled on the empty cache", "load (1 min)"])]
    lines.append(_row(["`legibml --help` (median of 5)", _num(d["help"]["median_seconds"], 2), "—", "—", "no",
                       _num(d["help"]["runs"][0]["load_1min"], 2)]))
    lines.append(_row(["`legibml compile --quiet`", _num(after["compile"]["wall_seconds"], 1), "—", "—",
                       "yes" if after["compile"]["compiled"] else "no", _num(after["compile"]["load_1min"], 2)]))
    lines.append(_row(["`GoalPredictor.load`, reaching model, tabletop (imports apart)",
                       _num(d["load_cold"]["load_seconds"], 1), _num(d["load_warm"]["median_load_seconds"], 2),
                       then("load", "load_seconds", 2), "yes" if d["load_cold"]["compiled"] else "no",
                       _num(d["load_cold"]["load_1min"], 2)]))
    if "demo_cold" in d:
        lines.append(_row(["`legibml demo --quiet`", _num(d["demo_cold"]["wall_seconds"], 1),
                           _num(d["demo_warm"]["wall_seconds"], 1), then("demo", "wall_seconds", 1),
                           "yes" if d["demo_cold"]["compiled"] else "no", _num(d["demo_cold"]["load_1min"], 2)]))
    lines.append("")
    lines.append(f"{d['cores']} cores, {d['threads']} torch thread(s), Python {d['python']}.")
    return "\n".join(lines)


def predictor_latency() -> str:
    """``GoalPredictor.update`` latency by number of goals and how costs are found (reaching model, one thread)."""
    data = _load("predictor.json")
    lines = [_header(["goals", "costs from", "updates", "median µs", "99th percentile µs", "largest µs", "load s"])]
    for r in data["latency"]:
        lines.append(_row([str(r["goals"]), r["costs"], f"{r['updates']:,}", f"{r['median_us']:,.0f}",
                           f"{r['p99_us']:,.0f}", f"{r['max_us']:,.0f}", _num(r["load_seconds"])]))
    return "\n".join(lines) + f"\n\n{data['machine']}; load average {data['load_average']:.2f} at the start."


def predictor_faithfulness() -> str:
    """The amortised belief against the exact one on the held-out recordings, by how costs are found."""
    data = _load("predictor.json")
    lines = [_header(["", "costs from", "samples", "largest difference", "99th percentile",
                      "share over 0.01", "accuracy amortised", "accuracy exact"])]
    for domain, d in data["domains"].items():
        for f in d["faithfulness"]:
            lines.append(_row([domain, f["costs"], str(f["samples"]), _num(f["max_difference"], 4),
                               _num(f["p99_difference"], 4), _num(f["share_over_0.01"]),
                               " / ".join(_num(a) for a in f["amortised_accuracy"]),
                               " / ".join(_num(a) for a in f["exact_accuracy"])]))
    return "\n".join(lines)


def objective_throughput() -> str:
    """Scenes per second of the batched objective, the literal reference and the peer's metric, timed alike."""
    data = _load("objective_throughput.json")
    lines = [_header(["", "scenes / s", "ratio to the reference", "ratio to the peer's metric"])]
    for r in data["rows"]:
        lines.append(_row([r["what"], f"{r['scenes_per_second']:,.1f}", f"{r['ratio']:,.0f}×",
                           f"{r['peer_ratio']:.3g}×"]))
    return "\n".join(lines) + (f"\n\n{data['machine']}; load {data['load_1min']:.2f}; scene {data['scene']}; "
                               f"batched and reference agree to {data['max_difference']:.1e}.")


def objective_profile() -> str:
    """Time of each stage of one batch of 512, from the same run's cProfile."""
    data = _load("objective_throughput.json")["profile"]
    lines = [_header(["stage", "ms per batch", "share"])]
    for r in data["stages"]:
        lines.append(_row([r["stage"], f"{r['seconds'] * 1e3:.1f}", f"{r['seconds'] / data['seconds']:.0%}"]))
    return "\n".join(lines) + f"\n\nThe whole objective: {data['seconds'] * 1e3:.1f} ms per batch under cProfile."


def spread_calibration() -> str:
    """The draws' spread against recorded people at 10-40 % of the way, per model card (held-out blocks)."""
    lines = [_header(["model card", "model", "κ", "blocks", "trajectories",
                      *(f"{f} recorded / drawn (ratio)" for f in ("0.1", "0.2", "0.3", "0.4"))])]
    for card in ("reaching", "walking"):
        data = json.loads((HERE.parent / "models" / f"{card}.json").read_text())
        for label, entry in (("learned", data["spread"]), ("shortest path", data["shortest_path_spread"])):
            cells = [f"`models/{card}.json`", label, _num(entry["scale"], 4), str(entry["check"].split()[1]),
                     str(entry["trajectories"])]
            cells += [f"{_num(r['recorded'])} / {_num(r['drawn'])} ({_num(r['ratio'], 2)})" for r in entry["fractions"]]
            lines.append(_row(cells))
    return "\n".join(lines)


def expected_estimator() -> str:
    """The expansion estimator against solving every draw, per model and draw count."""
    data = _load("expected_objective.json")
    lines = [_header(["model", "draws", "MARE", "mean |error| / ceiling", "max |error| / ceiling", "Spearman"])]
    for name, entry in data["models"].items():
        rows = [("512 (the reference's)", entry["expansion_at_512"])]
        rows += [(k, figures) for k, figures in entry["draws"].items()]
        for draws, figures in rows:
            lines.append(_row([name, str(draws), _num(figures["mare"], 4), _num(figures["mae_of_ceiling"], 4),
                               _num(figures["max_of_ceiling"], 4), _num(figures["spearman"], 4)]))
    lines.append("")
    lines.append(f"{data['layouts']} random layouts of `{data['scene']}`, reference {data['reference_draws']} draws "
                 f"through the model; {data['machine']}; load {data['load']:.2f}.")
    return "\n".join(lines)


def expected_speed() -> str:
    """Layouts per second of the exact and the expected objective, per model, batch and draw count."""
    data = _load("expected_objective.json")
    draws = sorted({int(k.split("_")[1]) for e in data["models"].values() for k in e["speed"]
                    if k.startswith("expected_")})
    lines = [_header(["model", "batch", "exact", *(f"expected, {k} draws" for k in draws)])]
    for name, entry in data["models"].items():
        speed = entry["speed"]
        lines.append(_row([name, str(speed["batch"]), f"{speed['exact_layouts_per_s']:,.0f}",
                           *(f"{speed[f'expected_{k}_layouts_per_s']:,.0f}" for k in draws)]))
    lines.append("")
    lines.append(f"{data['machine']}; load {data['load']:.2f}.")
    return "\n".join(lines)


def fraction_choice() -> str:
    """Spearman of each candidate fraction set's objective with accuracy on independent draws, per job."""
    data = _load("fraction_choice.json")
    lines = [_header(["job", "fractions", "expected: ρ at 10 / 20 / 30 %", "exact: ρ at 10 / 20 / 30 %",
                      "best / ceiling"])]
    for job, entry in data.items():
        for row in entry["candidates"]:
            lines.append(_row([job, str(row["fractions"]), " / ".join(_num(v, 2) for v in row["spearman_expected"]),
                               " / ".join(_num(v, 2) for v in row["spearman_exact"]), _num(row["ceiling_share"], 3)]))
    lines.append("")
    lines.append("; ".join(f"{job}: {entry['layouts']} layouts, objective on {entry['draws']} draws, accuracy on "
                           f"{entry['check_draws']} others" for job, entry in data.items()) + ".")
    return "\n".join(lines)


def search_ranking() -> str:
    """A timed tabletop search through the CLI, and its top elites against independent draws."""
    data = _load("search_ranking.json")
    acc = " / ".join(_num(v, 2) for v in data["spearman_accuracy"].values())
    fractions = " / ".join(data["spearman_accuracy"])
    lines = [_header(["search s", "layouts / s", "best / ceiling", "baseline", "elites", "outside the domain",
                      f"top {data['top']}: ρ with accuracy at {fractions}", "ρ with their objective"])]
    outside = max(v for v in data["out_of_domain"].values() if v is not None)
    lines.append(_row([f"{data['search_seconds']:.0f}", f"{data['layouts_per_second']:.0f}",
                       f"{data['best']:.1f} / {data['ceiling']:g} ({_num(data['best_of_ceiling'])})",
                       f"{data['baseline']:.1f}", str(data["elites"]), f"{outside:.0%}", acc,
                       _num(data["spearman_independent_objective"], 2)]))
    lines.append("")
    lines.append(f"{data['algorithm']}, seed {data['seed']}, the job's {data['objective']['draws']} draws; the check on "
                 f"{data['draws']} draws of seed {data['draw_seed']}; {data['machine']}, {data['threads']} threads; "
                 f"load {data['load']:.2f}.")
    return "\n".join(lines)


def search_algorithms(job: str) -> str:
    """QD score above the baseline, mean elite and best per algorithm over seeds, against MAP-Elites."""
    data = _load(f"search_algorithms_{job}.json")
    lines = [_header(["algorithm", "QD above baseline, median (range)", "× MAP-Elites'", "coverage",
                      "mean elite (range)", "best (range)", "beats MAP-Elites' mean elite / best on every seed",
                      "evaluations"])]
    for name, row in data["algorithms"].items():
        seeds, med = row["seeds"], row["median"]

        def span(key: str, digits: int = 1, seeds: dict = seeds) -> str:
            return f"{min(seeds[key]):,.{digits}f}–{max(seeds[key]):,.{digits}f}"

        beats = row.get("beats_map_elites_every_seed", {})
        lines.append(_row([name, f"{med['qd_above_baseline']:,.0f} ({span('qd_above_baseline', 0)})",
                           _num(row.get("qd_above_baseline_to_map_elites"), 2), _num(med["coverage"]),
                           f"{med['mean_elite_objective']:.1f} ({span('mean_elite_objective')})",
                           f"{med['best_objective']:.1f} ({span('best_objective')})",
                           " / ".join("yes" if beats.get(k) else "no" for k in ("mean_elite_objective",
                                                                                 "best_objective")),
                           f"{med['evaluations']:,.0f}"]))
    first = next(iter(data["algorithms"].values()))
    lines.append("")
    lines.append(f"`{data['job']}`, {data['seconds']:g} s a run, {len(first['seeds']['qd_score'])} seeds; baseline "
                 f"{first['baseline']:.1f} of a ceiling of {first['ceiling']:g}; {data['machine']}; "
                 f"load {data['load']:.2f}.")
    return "\n".join(lines)


def headlines() -> str:
    """The README's headline figures, each from its benchmark's JSON."""
    ranking = _load("search_ranking.json")
    blocks = _load("block_validation.json")
    predictor = _load("predictor.json")
    latency = next(r for r in predictor["latency"] if r["goals"] == 10 and r["costs"] == "table")
    study = _load("study_tabletop.json")

    def at_20(scheme: str) -> str:
        learned, straight = blocks[scheme]["learned"], blocks[scheme]["straight"]
        return f"{_num(learned['accuracy'][1])} / {_num(straight['accuracy'][1])} on {learned['n']}"

    earlier = []
    for report in study["reports"]:
        baseline = next(c for c in report["conditions"] if c["name"] == "Baseline" and c["model"].endswith(".pt"))
        change = next(d for d in report["differences"] if d["condition"] == "Both Optimized"
                      and d["model"] == baseline["model"] and d["against"] == "Baseline"
                      and d["metric"] == "fraction_at_correct_commit")
        earlier.append((report["humans"], change["mean"] / baseline["fraction_at_correct_commit"]["mean"]))
    lines = [_header(["what", "figure", "in RESULTS.md"])]
    lines.append(_row([f"a {ranking['search_seconds']:.0f} s search of the tabletop job ({ranking['algorithm']}, learned "
                       "reaching model)",
                       f"best {ranking['best']:.1f} of a ceiling of {ranking['ceiling']:g}, from the shipped layout's "
                       f"{ranking['baseline']:.1f}; the top {ranking['top']} elites' objective on "
                       f"{ranking['draws']} independent draws: Spearman "
                       f"{_num(ranking['spearman_independent_objective'], 3)}",
                       "A search's ranking, checked on people it did not see"]))
    lines.append(_row(["held-out goal prediction at 20 % of the way: accuracy, learned model / straight line",
                       f"reaching {at_20('kinect-valid')} Kinect reaches; walking {at_20('thor-helmets')} THÖR-MAGNI "
                       "walks", "Block validation of the learned cost"]))
    lines.append(_row([f"an online predictor update, {latency['goals']} goals, reaching model's tables",
                       f"median {latency['median_us']:.0f} µs, 99th percentile {latency['p99_us']:.0f} µs "
                       f"({predictor['machine']})", "The online goal predictor"]))
    lines.append(_row(["H1: the learned Both Optimized layout against the Baseline, the fraction of the reach at the "
                       "robot's first correct commitment",
                       " / ".join(f"{_num(100 * share, 0)} %" for _, share in earlier) + " under "
                       + " / ".join(humans for humans, _ in earlier) + " people",
                       "The studies in closed loop"]))
    return "\n".join(lines)


#: The study tables' columns: (measure, heading, digits).
STUDY_COLUMNS = {
    "tabletop": (("fraction_at_correct_commit", "fraction of the reach at the first correct commitment", 3),
                 ("time_to_correct_commit", "time to it, s", 2), ("wrong_commit_rate", "wrong first", 3),
                 ("no_commit_rate", "none", 3), ("task_time", "task time, s", 1), ("robot_idle", "robot idle, s", 1),
                 ("both_moving", "both moving, s", 1)),
    "warehouse": (("replans_per_trip", "replans per trip", 2),
                  ("fraction_at_correct_commit", "fraction of the walk at the first correct commitment", 3),
                  ("wrong_commit_rate", "wrong first", 3), ("robot_task_time", "robot task time, s", 1),
                  ("min_distance", "least distance, m", 2), ("near_collisions_per_trip", "near-collisions per trip", 3)),
}


def study(name: str) -> str:
    """A study's rows under each kind of people, then each row's paired difference against its Baseline."""
    data = _load(f"study_{name}.json")
    columns = STUDY_COLUMNS[name]

    def cell(value: Any, digits: int, sign: bool = False) -> str:
        fmt = f"+.{digits}f" if sign else f".{digits}f"
        if isinstance(value, dict):
            return (f"{value['mean']:{fmt}} [{value['low']:{fmt}}, {value['high']:{fmt}}]").replace("-", "−")
        return f"{value:{fmt}}".replace("-", "−")

    lines = [_header(["people", "condition", "model", *(c[1] for c in columns)])]
    for report in data["reports"]:
        for entry in report["conditions"]:
            lines.append(_row([report["humans"], entry["name"], Path(entry["model"]).name,
                               *(cell(entry[key], digits) for key, _, digits in columns)]))
    lines.append("")
    lines.append("Paired differences (mean and 95 % interval, the same simulated people): each row against the "
                 "Baseline of its model, and each learned row against the same condition's shortest-path row:")
    lines.append("")
    lines.append(_header(["people", "condition", "model", "against", *(c[1] for c in columns)]))
    for report in data["reports"]:
        rows: dict[tuple[str, str, str], dict[str, Any]] = {}
        for d in report["differences"]:
            rows.setdefault((d["condition"], d["model"], d["against"]), {})[d["metric"]] = d
        for (condition, model, against), metrics in rows.items():
            lines.append(_row([report["humans"], condition, Path(model).name, against,
                               *(cell(metrics[key], digits, sign=True) for key, _, digits in columns)]))
    first = data["reports"][0]
    lines.append("")
    reused = f", {data['reused_episode_files']} (row, kind) results reused" if data["reused_episode_files"] else ""
    lines.append(f"`{data['command']}`: {first['episodes']} simulated people a row and kind; "
                 f"{data['seconds']:.0f} s{reused}; {data['machine']}; load {data['load']:.2f}.")
    return "\n".join(lines)


def four_conditions() -> str:
    """The four conditions' best layouts: objective, exact objective, accuracy and mean P(true) on other draws."""
    d = _load("four_conditions.json")
    fractions = d["fractions"]
    header = " / ".join(f"{f:.0%}" for f in fractions)
    lines = [_header(["condition", "objective", "exact objective", f"accuracy {header}", f"mean P(true) {header}",
                      "active barriers", "evaluations", "search s"])]
    for name, row in d["rows"].items():
        accuracy = " / ".join(_num(row[f"accuracy@{f:g}"]) for f in fractions)
        p_true = " / ".join(_num(row[f"p_true@{f:g}"]) for f in fractions)
        spent = [f"{row['evaluations']:,.0f}", _num(row["seconds"], 0)] if "seconds" in row else ["—", "—"]
        lines.append(_row([name, _num(row["objective"], 1), _num(row["exact"], 1), accuracy, p_true,
                           f"{row['barriers']:g}", *spent]))
    lines.append("")
    lines.append(f"`{d['job']}` ({d['algorithm']}, {d['model']}), {d['seconds']:g} s a search, {d['seeds']} seed(s), "
                 f"the medians; accuracy on {d['draws']} draws of seed {d['draw_seed']}; {d['machine']}; "
                 f"load {d['load']:.2f}.")
    return "\n".join(lines)


def predictor_adaptive() -> str:
    """``update`` latency of the belief over two models and of the reaching model alone (medians of the runs)."""
    d = _load("predictor_adaptive.json")
    names = {"reaching + shortest-path": "reaching model and straight line (`AdaptivePredictor`)",
             "reaching": "reaching model alone (`GoalPredictor`), same stream"}
    lines = [_header(["predictor", "median µs", "p99 µs", "load s"])]
    for key, row in d["summary"].items():
        lines.append(_row([names[key], f"{row['median_us']:,.0f} ({row['cpu_median_us']:,.0f})",
                           f"{row['p99_us']:,.0f} ({row['cpu_p99_us']:,.0f})",
                           f"{row['load_seconds_min']:.1f}–{row['load_seconds_max']:.1f}"]))
    lines.append("")
    lines.append(f"{d['machine']}; {next(iter(d['summary'].values()))['runs']} runs each; load "
                 f"{d['load_average']:.2f}.")
    return "\n".join(lines)


def adaptive_schemes() -> str:
    """The straight line, the learned model and the adaptive predictor per block scheme: accuracy and mean log P
    at 10-40 %, overall and over trajectories with at least 3 and 10 earlier ones of their group."""
    d = _load("adaptive_prediction.json")["results"]
    fractions = ("0.1", "0.2", "0.3", "0.4")
    lines = [_header(["scheme", "predictor", "n", *(f"acc {f}" for f in fractions), *(f"log P {f}" for f in fractions)])]
    names = {"straight": "straight line", "learned": "learned", "adaptive": "**adaptive**"}
    for scheme, entry in d.items():
        for after in ("", "_after_3", "_after_10"):
            for kind, name in names.items():
                row = entry.get(kind + after)
                if row is None or not row["n"]:
                    continue
                label = name + (f", after {after.rsplit('_', 1)[1]}" if after else "")
                lines.append(_row([scheme, label, str(row["n"]), *(_num(a) for a in row["accuracy"]),
                                   *(_num(v) for v in row["log_p"])]))
    return "\n".join(lines)


def adaptive_intervals() -> str:
    """The adaptive predictor minus each model: 95 % paired bootstrap intervals by walks (and people), per scheme."""
    d = _load("adaptive_prediction.json")["results"]
    fractions = ("0.1", "0.2", "0.3", "0.4")

    def span(bounds: list[float], scale: float, digits: int) -> str:
        lo, hi = (f"{scale * v:+.{digits}f}".replace("-", "−") for v in bounds)
        return f"{lo} to {hi}"

    lines = [_header(["scheme", "adaptive −", *(f"acc {f} (points)" for f in fractions),
                      *(f"log P {f}" for f in fractions)])]
    for scheme, entry in d.items():
        for kind, name in (("learned", "learned"), ("straight", "straight line")):
            for by in ("walks", "people"):
                row = entry["difference"].get(f"{kind}_by_{by}")
                if row is None:
                    continue
                lines.append(_row([scheme, f"{name} ({by})", *(span(b, 100.0, 1) for b in row["accuracy"]),
                                   *(span(b, 1.0, 3) for b in row["log_p"])]))
    return "\n".join(lines)


def adaptive_verdicts() -> str:
    """Per block scheme, whether the adaptive predictor keeps within the issue's margins of the better model."""
    d = _load("adaptive_prediction.json")["results"]

    def signed(values: list[float], scale: float, digits: int) -> str:
        return " / ".join(f"{scale * v:+.{digits}f}".replace("-", "−") for v in values)

    labels = {"overall": "overall", "after_3": "after 3", "after_10": "after 10"}
    lines = []
    for scheme, entry in d.items():
        v = entry["verdict"]
        parts = [f"{labels[k]}: {'met' if c['met'] else '**not met**'} (accuracy − better "
                 f"{signed(c['accuracy_minus_better'], 100.0, 1)} points, log P − better "
                 f"{signed(c['log_p_minus_better'], 1.0, 3)})" for k, c in v.items() if isinstance(c, dict)]
        kept = v.get("gain_kept_after_3")
        if kept is not None:
            parts.append("learned model's gain kept after 3: " + " / ".join(
                "—" if g is None else f"{100 * g:.0f} %" for g in kept))
        if "replay_gap" in entry:
            parts.append(f"replay − evaluate --adapt accuracy ≤ {entry['replay_gap']:.3f}")
        lines.append(f"- `{scheme}`: " + "; ".join(parts) + ".")
    return "\n".join(lines)


def model_card(name: str) -> str:
    """A shipped model card's held-out evaluation: accuracy, mean log P and Brier, learned / shortest path."""
    card = json.loads((HERE.parent / "models" / f"{name}.json").read_text())["evaluation"]
    lines = [_header(["fraction", "accuracy learned / shortest-path", "mean log P(true)", "Brier"])]
    for mine, line in zip(card["learned"], card["shortest_path"]):
        lines.append(_row([f"{mine['fraction']:g}", f"{_num(mine['accuracy'])} / {_num(line['accuracy'])}",
                           f"{_num(mine['mean_log_prob'])} / {_num(line['mean_log_prob'])}",
                           f"{_num(mine['brier'])} / {_num(line['brier'])}"]))
    return "\n".join(lines)


TABLES: dict[str, Callable[[], str]] = {
    "spread-calibration": spread_calibration,
    "expected-estimator": expected_estimator,
    "expected-speed": expected_speed,
    "fraction-choice": fraction_choice,
    "search-ranking": search_ranking,
    "search-algorithms-tabletop": lambda: search_algorithms("tabletop"),
    "search-algorithms-warehouse": lambda: search_algorithms("warehouse"),
    "four-conditions": four_conditions,
    "objective-throughput": objective_throughput,
    "objective-profile": objective_profile,
    "block-validation": block_validation,
    "block-intervals": block_intervals,
    "adaptive-schemes": adaptive_schemes,
    "adaptive-intervals": adaptive_intervals,
    "adaptive-verdicts": adaptive_verdicts,
    "calibration": calibration,
    "model-card-walking": lambda: model_card("walking"),
    "model-card-reaching": lambda: model_card("reaching"),
    "recording-conditions": recording_conditions,
    "predictor-replay": predictor_replay,
    "predictor-commitments": predictor_commitments,
    "peer-commitments": lambda: predictor_commitments("peer_intent_rule.json"),
    "predictor-latency": predictor_latency,
    "predictor-adaptive": predictor_adaptive,
    "predictor-faithfulness": predictor_faithfulness,
    "gradient-check": gradient_check,
    "gradient-check-expected": lambda: gradient_check(("gradient_check_expected.json",)),
    "gradient-scan": gradient_scan,
    "threads": threads,
    "large-task": large_task,
    "generator-speed": generator_speed,
    "endless-reach": endless_reach,
    "per-state-barriers": lambda: per_state_barriers(("per_state_barriers.json", "per_state_barriers_scale1.json")),
    "per-state-barriers-learned": lambda: per_state_barriers(("per_state_barriers_learned_warehouse.json",
                                                              "per_state_barriers_learned_tabletop.json")),
    "generator-agreement": lambda: generator_agreement("generator_agreement.json", 40),
    "generator-agreement-warehouse": lambda: generator_agreement("generator_agreement_warehouse.json", 40),
    "first-run": first_run,
    "study-tabletop": lambda: study("tabletop"),
    "study-warehouse": lambda: study("warehouse"),
}

#: The README's generated tables.
README_TABLES: dict[str, Callable[[], str]] = {
    "headlines": headlines,
}


def figure(file: str, key: str, spec: str) -> str:
    """The figure at ``key`` of ``benchmarks/results/FILE`` as ``format(value, spec)``, with a true minus sign.

    Raises:
        KeyError: No such key (or reduction).
    """
    key, _, reduction = key.partition("|")
    value: Any = _load(file)
    parts = key.split(".")
    while parts:  # a dict's key may hold dots itself ("accuracy@0.1"): the longest that is one
        if isinstance(value, list):
            value = value[int(parts.pop(0))]
            continue
        n = next((n for n in range(len(parts), 0, -1) if ".".join(parts[:n]) in value), 1)
        value = value[".".join(parts[:n])]
        del parts[:n]
    if reduction:
        value = REDUCTIONS[reduction](list(value))
    if spec.endswith("pt"):  # a share in percentage points: 100 × value, formatted by the rest of the spec
        value, spec = 100 * value, spec[:-2]
    return format(value, spec).replace("-", "−")


def render(text: str, tables: dict[str, Callable[[], str]] | None = None) -> str:
    """``text`` with every marked table and figure regenerated.

    Args:
        text: A document with table markers.
        tables: The tables it may name (default ``TABLES``, RESULTS.md's).

    Raises:
        KeyError: A marker names no known table.
    """
    known = TABLES if tables is None else tables

    def replace(match: re.Match[str]) -> str:
        return match.group(1) + known[match.group("name")]() + "\n" + match.group(4)

    def replace_figure(match: re.Match[str]) -> str:
        return match.group(1) + figure(match.group("file"), match.group("key"), match.group("format")) + match.group(6)

    return FIGURE.sub(replace_figure, MARKER.sub(replace, text))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a table differs from its JSON")
    args = parser.parse_args()
    status = 0
    for document, tables in ((DOCUMENT, TABLES), (README, README_TABLES)):
        text = document.read_text()
        fresh = render(text, tables)
        missing = set(tables) - {m.group("name") for m in MARKER.finditer(text)}
        if missing:
            print(f"{document.name} has no marker for: {', '.join(sorted(missing))}", file=sys.stderr)
            status = 1
        elif args.check:
            if fresh != text:
                print(f"{document.name} tables or figures differ from benchmarks/results/*.json: run python "
                      "benchmarks/tables.py",
                      file=sys.stderr)
                status = 1
        else:
            document.write_text(fresh)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
