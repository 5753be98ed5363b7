"""A study's tables and plots: ``study.md``, ``commit.png`` and (warehouse) ``replans.png``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from legibml.atomic import write_atomically, write_text_atomically

#: Columns of a kind's table: (measure, heading, format).
COLUMNS = {
    "tabletop": (("fraction_at_correct_commit", "fraction of the reach at the first correct commitment", ".3f"),
                 ("time_to_correct_commit", "time to it, s", ".2f"),
                 ("wrong_commit_rate", "wrong first commitments", ".3f"),
                 ("no_commit_rate", "no commitment", ".3f"),
                 ("task_time", "task time, s", ".1f"),
                 ("robot_idle", "robot idle, s", ".1f"),
                 ("both_moving", "both moving, s", ".1f")),
    "warehouse": (("replans_per_trip", "replans per trip", ".2f"),
                  ("fraction_at_correct_commit", "fraction of the walk at the first correct commitment", ".3f"),
                  ("wrong_commit_rate", "wrong first commitments", ".3f"),
                  ("robot_task_time", "robot task time, s", ".1f"),
                  ("min_distance", "least distance, m", ".2f"),
                  ("near_collisions_per_trip", "near-collisions per trip", ".3f")),
}


def _cell(value: Any, fmt: str) -> str:
    if isinstance(value, dict):
        return f"{value['mean']:{fmt}} [{value['low']:{fmt}}, {value['high']:{fmt}}]"
    return f"{value:{fmt}}"


def table(study: str, report: dict[str, Any]) -> str:
    """A kind's markdown table: every row's measures (means with their 95 % intervals)."""
    columns = COLUMNS[study]
    lines = ["| condition | model | " + " | ".join(c[1] for c in columns) + " |",
             "|---|---|" + "---|" * len(columns)]
    for entry in report["conditions"]:
        cells = [_cell(entry[key], fmt) for key, _, fmt in columns]
        lines.append(f"| {entry['name']} | {Path(entry['model']).name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def differences_table(study: str, report: dict[str, Any], against: str = "Baseline") -> str:
    """A kind's paired differences against the Baseline (or, with ``against="shortest-path"``, of each learned row
    against the same condition's shortest-path row): mean and 95 % interval, one row per condition."""
    columns = COLUMNS[study]
    lines = ["| condition | model | " + " | ".join(c[1] for c in columns) + " |",
             "|---|---|" + "---|" * len(columns)]
    rows: dict[tuple[str, str], dict[str, dict[str, float]]] = {}
    for d in report["differences"]:
        if d["against"] == against:
            rows.setdefault((d["condition"], d["model"]), {})[d["metric"]] = d
    for (name, model), metrics in rows.items():
        cells = [f"{metrics[key]['mean']:+{fmt}} [{metrics[key]['low']:+{fmt}}, {metrics[key]['high']:+{fmt}}]"
                 for key, _, fmt in columns]
        lines.append(f"| {name} | {Path(model).name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_outputs(folder: Path, study: str, reports: dict[str, dict[str, Any]]) -> None:
    """Write ``study.md`` and the plots of every kind into ``folder``."""
    parts = [f"# The {study} study\n"]
    for kind, report in reports.items():
        parts.append(f"## People: {kind} ({report['episodes']} episodes a row)\n")
        parts.append(table(study, report) + "\n")
        parts.append("Paired differences against the Baseline (same model, same simulated people):\n")
        parts.append(differences_table(study, report) + "\n")
        parts.append("Each condition searched against learned motion against the same condition searched against the "
                     "shortest path (each predicted with its own model; same people):\n")
        parts.append(differences_table(study, report, "shortest-path") + "\n")
    write_text_atomically(folder / "study.md", "\n".join(parts))
    _plot(folder / "commit.png", reports, "fraction_at_correct_commit",
          "share of the reach's duration at the first correct commitment")
    if study == "warehouse":
        _plot(folder / "replans.png", reports, "replans_per_trip", "replans per trip")


def _plot(path: Path, reports: dict[str, dict[str, Any]], key: str, label: str) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(reports), 3.8))
    axes = fig.subplots(1, len(reports), squeeze=False)[0]
    for ax, (kind, report) in zip(axes, reports.items()):
        models = list(dict.fromkeys(entry["model"] for entry in report["conditions"]))
        names = list(dict.fromkeys(entry["name"] for entry in report["conditions"]))
        width = 0.8 / len(models)
        for m, model in enumerate(models):
            xs: list[float] = []
            means: list[float] = []
            errors: list[list[float]] = [[], []]
            for entry in report["conditions"]:
                if entry["model"] != model:
                    continue
                value = entry[key]
                xs.append(names.index(entry["name"]) + (m - (len(models) - 1) / 2) * width)
                means.append(value["mean"])
                errors[0].append(value["mean"] - value["low"])
                errors[1].append(value["high"] - value["mean"])
            ax.bar(xs, means, width, yerr=errors, capsize=3, label=Path(model).name)
        ax.set_xticks(range(len(names)), [n.replace(" ", "\n") for n in names], fontsize=7)
        ax.set_title(f"people: {kind}", fontsize=9)
        ax.set_ylabel(label, fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
