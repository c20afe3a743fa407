"""The reproduction's report: its tables, ``tables.md`` and ``index.html``
(`mjcomm.cli.reproduce`)."""

from __future__ import annotations

import json
from pathlib import Path

from mjcomm.cli.reproduce_parts import (
    BEYOND,
    CURVES,
    describe_per_invocation,
    imported_figure,
    per_invocation,
    run_dirs,
)
from mjcomm.training import run as R


def learning_curves_figure(out: Path, names: list[str]) -> str | None:
    from mjcomm.viz import plots

    curves = [n for n in names if n in CURVES]
    if not curves:
        return None
    theirs = imported_figure(out, curves, "learning_curves.png")
    if theirs is not None:
        return theirs  # the same runs' figure, where they were taken from
    dirs = run_dirs(out, curves)
    runs = {CURVES[name]: R.read_metrics(dirs[name]) for name in curves}
    # no one baseline line: the conditions' intent distributions differ
    plots.learning_curves(runs, None, out / "learning_curves.png")
    return "learning_curves.png"


def curves_table(out: Path, names: list[str]) -> list[dict]:
    rows = []
    dirs = run_dirs(out, [n for n in names if n in CURVES])
    for name in dirs:
        ev = json.loads((dirs[name] / "eval.json").read_text())
        rows.append(
            {
                "condition": CURVES[name],
                "config": name,
                "sp_mean": ev["sp_mean"],
                "cp_mean": ev["cp_mean"],
                "cp_std": ev["cp_std"],
                "majority_baseline": ev["majority_baseline"],
            }
        )
    return rows


def beyond_table(out: Path, names: list[str]) -> list[dict]:
    """One row per frequency-ordered run of ``names`` (`BEYOND`): its SP, CP, observers and
    frequency-energy Spearman, the same figures of the paper-method run it is compared with
    (None where that run is not part of the reproduction) and the paper's observer figures."""
    from mjcomm.evaluation import paper

    def figures(ev: dict) -> dict:
        return {
            "sp_mean": ev["sp_mean"],
            "cp_mean": ev["cp_mean"],
            "cp_sem": ev["cp_sem"],
            "observer": {o: ev["observer"][o]["final_mean"] for o in paper.INPUTS},
            "spearman_mean": ev["energy"]["spearman_mean"],
        }

    ours = [n for n in names if n in BEYOND]
    dirs = run_dirs(out, ours + [BEYOND[n] for n in ours if BEYOND[n] in names])
    rows = []
    for name in ours:
        ev = json.loads((dirs[name] / "eval.json").read_text())
        cfg = json.loads((dirs[name] / "config.json").read_text())["config"]
        base = dirs.get(BEYOND[name])
        theirs = paper.PAPER.get((cfg["n_intents"], False), {}).get(cfg["receiver_input"], {})
        rows.append(
            {
                "config": name,
                "compared_with": BEYOND[name],
                "n_intents": cfg["n_intents"],
                "receiver_input": cfg["receiver_input"],
                "majority_baseline": ev["majority_baseline"],
                "frequency_method": figures(ev),
                "paper_method": figures(json.loads((base / "eval.json").read_text()))
                if base
                else None,
                "paper_observer": {o: theirs.get(o) for o in paper.INPUTS},
            }
        )
    return rows


def _beyond_markdown(rows: list[dict]) -> list[str]:
    lines = [
        "## Beyond the paper: intents in order of frequency, noise as a disturbance",
        "",
        "The observer experiments without the torque curriculum, trained with mjcomm's "
        "frequency-ordered method (docs/grounding.md), beside the same experiment trained "
        "with the paper's method and the paper's figures. Observer cells: final accuracy on "
        "held-out senders (mean over folds); Spearman: frequency against energy, +1 when the "
        "most frequent intent is the cheapest.",
        "",
        "| N | receivers read | method | SP | CP (sem) | observer: trajectory | "
        "observer: energy | Spearman |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]

    def cells(f: dict) -> str:
        return (
            f"{f['sp_mean']:.3f} | {f['cp_mean']:.3f} ({f['cp_sem']:.3f}) | "
            f"{f['observer']['trajectory']:.3f} | {f['observer']['energy']:.3f} | "
            f"{f['spearman_mean']:+.2f}"
        )

    for r in rows:
        head = f"| {r['n_intents']} | {r['receiver_input']} |"
        lines.append(f"{head} frequency-ordered | {cells(r['frequency_method'])} |")
        if r["paper_method"]:
            lines.append(f"{head} paper's (mjcomm) | {cells(r['paper_method'])} |")
        p = r["paper_observer"]
        lines.append(
            f"{head} the paper's figures | - | - | {p['trajectory'] or '-'} | "
            f"{p['energy'] or '-'} | - |"
        )
    return lines + [""]


def format_markdown(result: dict) -> str:
    """The tables as Markdown, every mjcomm figure beside the paper's (quoted, labelled)."""
    # long: the report's tables in reading order, each a few rows of Markdown
    from mjcomm.evaluation import paper

    lines = [
        "# mjcomm reproduction of Bullard et al.",
        "",
        f"Command: `{result['command']}`  ",
        f"Scale: {result['scale']} (1 = the paper's: 10 pairs, batch 1024, 2000 iterations)  ",
        f"Device: {describe_per_invocation(per_invocation(result, 'devices'))}"
        + (" (imported runs name theirs below)" if result.get("imported") else "")
        + "  ",
        f"Commit: {describe_per_invocation(per_invocation(result, 'commit'))}  ",
        _wall_line(result),
        "",
    ]
    for source, entry in result.get("imported", {}).items():
        wall = ""
        if entry["wall_s"] is not None:
            wall = f", {entry['wall_s']:.0f} s wall"
            if not entry["wall_of_every_invocation"]:
                wall += " (its last invocation only)"
        lines.append(
            f"- {', '.join(entry['runs'])}: taken from `{source}` (device "
            f"{_joined(entry['devices'])}, commit {entry['commit']}{wall}; "
            "not counted in the wall time above)"
        )
    if result.get("imported"):
        lines += [_all_parts_line(result), ""]
    timings = result.get("timings", {})
    if len(result.get("invocations", [])) > 1 and timings:
        lines += ["Timings of the last invocation:", ""]
    for name, t in timings.items():
        grid = t.get("grid", {})
        if "train_s" in t or "eval_s" in t:
            parts = [f"{len(t['runs'])} runs"]
            if "train_s" in t:
                parts.append(f"train {t['train_s']:.0f} s")
            if "iterations_per_s" in grid:
                parts.append(
                    f"{grid['iterations_per_s']:.2f} iterations/s after a first chunk of "
                    f"{grid['first_chunk_s']:.0f} s (compiles included)"
                )
            if "eval_s" in t:
                part = f"evaluation {t['eval_s']:.0f} s"
                if "eval_ahead" in t:
                    part += (
                        f" (programs compiled beside training; waited "
                        f"{t['eval_ahead']['compile_wait_s']:.0f} s for compiles, ran "
                        f"{t['eval_ahead']['run_s']:.0f} s)"
                    )
                parts.append(part)
            lines.append(f"- {name}: " + ", ".join(parts))
    if any("train_s" in t or "eval_s" in t for t in timings.values()):
        lines.append("")
    if result["curves"]:
        lines += [
            "## The four conditions, N = 10 (end of training, fresh episodes)",
            "",
            "The paper shows these as learning curves only (no numbers to quote); see "
            + (", ".join(f"[{Path(f).name}]({f})" for f in result.get("figures", [])) or "-")
            + ".",
            "",
            "| condition | SP | CP (mean ± std over sender-receiver pairs) | majority baseline |",
            "| --- | --- | --- | --- |",
        ]
        for r in result["curves"]:
            lines.append(
                f"| {r['condition']} | {r['sp_mean']:.3f} | {r['cp_mean']:.3f} ± "
                f"{r['cp_std']:.3f} | {r['majority_baseline']:.3f} |"
            )
        lines.append("")
    for t in result["observer_tables"]:
        curr = "torque curriculum" if t["curriculum"] else "no curriculum"
        lines += [
            f"## External observer, N = {t['n_intents']}, {curr} "
            f"(majority baseline {t['majority_baseline']:.3f})",
            "",
            "Rows: what receivers read in training; columns: what the observer reads. Each cell: "
            "mjcomm's final observer accuracy (mean ± std over folds), then the paper's figure.",
            "",
            "| train input | observer: trajectory | observer: energy |",
            "| --- | --- | --- |",
        ]
        for train in paper.INPUTS:
            cells = []
            for obs in paper.INPUTS:
                cell = t["cells"].get(train, {}).get(obs)
                ours = f"{cell[0]:.3f} ± {cell[1]:.3f}" if cell else "(not run)"
                theirs = (t["paper"] or {}).get(train, {}).get(obs)
                cells.append(f"{ours} (paper: {theirs if theirs is not None else '-'})")
            lines.append(f"| {train} | {cells[0]} | {cells[1]} |")
        lines.append("")
    if result.get("beyond"):
        lines += _beyond_markdown(result["beyond"])
    for task in result["discrete"]:
        lines += [
            f"## Discrete domain, Task {task['task']} (CP, mean ± std over seeds)",
            "",
            "| condition | mjcomm | paper |",
            "| --- | --- | --- |",
        ]
        for cond, row in task["conditions"].items():
            lines.append(f"| {cond} | {row['ours']} | {row['paper']} |")
        lines.append("")
    lines += [
        "Paper figures are quoted from Bullard et al.; they come from the paper's own simulator "
        "and arm, so they are a reference, not a target: no setting was tuned per cell.",
        "",
    ]
    return "\n".join(lines)


def _joined(devices: str | list[str] | None) -> str:
    """An imported entry's devices: a string, or a list in an imported.json written before
    devices were recorded per invocation."""
    if isinstance(devices, list):
        return ", ".join(devices)
    return devices or "?"


def _all_parts_line(result: dict) -> str:
    """The wall time of this invocation's reproduction and of every imported part, summed."""
    entries = list(result["imported"].values())
    total = result.get("total_wall_s", result["wall_s"]) + sum(e["wall_s"] or 0 for e in entries)
    partial = any(e["wall_s"] is None or not e["wall_of_every_invocation"] for e in entries)
    return (
        f"All parts together: {'at least ' if partial else ''}{total:.0f} s wall, compiles "
        "included"
        + (" (a part that records only its last invocation counts that one)" if partial else "")
    )


def _wall_line(result: dict) -> str:
    runs = result.get("invocations", [])
    if len(runs) <= 1:
        text = f"Wall time: {result['wall_s']:.0f} s, compiles included"
    else:

        def state(r: dict) -> str:
            if r["completed"]:
                return ""
            return " (stopped)" if r.get("stopped") else " (cut off)"

        states = [state(r) for r in runs]
        each = ", ".join(f"{r['wall_s']:.0f} s{st}" for r, st in zip(runs, states, strict=True))
        text = f"Wall time: {result['total_wall_s']:.0f} s over {len(runs)} invocations ({each}), "
        text += "compiles included"
        if " (cut off)" in states:
            text += (
                "; an invocation that was cut off counts up to its last logged line, and work "
                "after its last checkpoint was done again"
            )
        if " (stopped)" in states:
            text += (
                "; one that stopped on a signal checkpointed the end of its last chunk, so "
                "none of its training was done again"
            )
    if result.get("earlier_invocations_unrecorded"):
        text += "; earlier invocations, from before the log was kept, are not counted"
    return text


def _page(markdown: str, result: dict) -> str:
    import html

    figs = "".join(
        f"<p><img src='{f}' style='max-width:100%' alt='{f}'></p>" for f in result["figures"]
    )
    runs = "".join(f"<li><a href='runs/{n}/eval.json'>{n}</a></li>" for n in result["configs"])
    return (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>mjcomm reproduce"
        "</title></head><body style='font-family:system-ui,sans-serif;max-width:1100px;"
        "margin:2em auto'><pre style='white-space:pre-wrap'>"
        + html.escape(markdown)
        + f"</pre>{figs}<h2>Runs</h2><ul>{runs}</ul></body></html>\n"
    )
