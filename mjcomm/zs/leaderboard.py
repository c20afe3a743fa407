"""The leaderboard (`mjcomm benchmark table`): many methods' results.json side by side, one table
per task (methods x figures, the IQM over seeds with its interval, raw and normalised), as
Markdown and as a static HTML page. Results of one suite and one pool only: figures scored
against other partners or rules are not comparable. Nothing here trains or scores."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from mjcomm.zs.results import (
    NORMALISED,
    BenchmarkError,
    cell,
    markdown_html,
    pool_kin,
    read_results,
)

COLUMNS = (
    ("sp", "SP"),
    ("cp", "CP"),
    ("cp_to_pool", "to pool"),
    ("cp_from_pool", "from pool"),
    ("observer_trajectory_on_method", "obs. traj."),
    ("observer_energy_on_method", "obs. energy"),
    ("causal_shuffled_sp", "shuffled"),
    ("energy_spearman", "Spearman"),
)
"""The figures a leaderboard shows per task, with their column labels (`mjcomm.zs.results`
defines them)."""


CONTROLS = {
    "scripted": "one code shared by construction, so CP should equal SP",
    "scripted_permuted": "the same gestures with each pair's own intent order, so CP should fall"
    " toward chance while SP stays",
}
"""The built-in controls (`mjcomm.methods.baselines`): rows that show the benchmark tells a
shared code from private ones."""


def gather(paths: Iterable[Path | str]) -> list[dict]:
    """The results behind ``paths``, in the order given: each a results.json, a folder holding
    one, or a folder of such folders (sorted by name, as `eval/benchmark_baselines.py` writes
    them).

    Raises:
        BenchmarkError: a path that holds no results.json, or one that is not valid.
    """
    results = []
    for path in map(Path, paths):
        if path.is_dir() and not (path / "results.json").is_file():
            found = sorted(p for p in path.iterdir() if (p / "results.json").is_file())
            if not found:
                raise BenchmarkError(
                    f"{str(path)!r} holds no results.json, nor folders that do: give results of "
                    "`mjcomm benchmark`"
                )
            results += [read_results(p) for p in found]
        else:
            results.append(read_results(path))
    return results


def check_comparable(results: list[dict]) -> None:
    """Refuses results of more than one suite or pool, with one line naming the first that
    differs.

    Raises:
        BenchmarkError: no results, or results of other suites or pools.
    """
    if not results:
        raise BenchmarkError("no results: give results.json files or their folders")
    first = results[0]
    for r in results[1:]:
        name = r["method"]["name"]
        if r["suite_hash"] != first["suite_hash"]:
            raise BenchmarkError(
                f"{name} ran on suite {r.get('suite')} ({r['suite_hash']}), "
                f"{first['method']['name']} on {first.get('suite')} ({first['suite_hash']}): "
                "a leaderboard holds results of one suite"
            )
        if r["pool"]["hash"] != first["pool"]["hash"]:
            raise BenchmarkError(
                f"{name} was scored against another pool than {first['method']['name']}: "
                "a leaderboard holds results of one pool"
            )


def _interval(r: dict) -> str:
    """The interval method the results record (older results did not record one)."""
    for task in r["tasks"].values():
        return task["metrics"]["sp"].get("interval", "not recorded")
    return "not recorded"


def leaderboard_markdown(results: list[dict], command: str | None = None) -> str:
    """The leaderboard as Markdown: which results (scale, seeds, interval, commit, complete),
    then per task the raw figures and the normalised ones, one row per result.

    Args:
        results: results.json contents of one suite and pool (`check_comparable`), in row order.
        command: the command that made the results, for the page's header (optional).
    """
    check_comparable(results)
    first = results[0]
    tasks: dict[str, dict] = {}
    for r in results:
        for name, t in r["tasks"].items():
            tasks.setdefault(name, t)
    lines = [
        f"# Leaderboard: {first.get('suite', '?')}",
        "",
        f"{len(results)} results against the pool `{first['pool'].get('path', '?')}`"
        f" (SHA-256 `{first['pool']['hash'][:16]}`), suite hash `{first['suite_hash']}`."
        " Each cell: the interquartile mean over seeds [its 95% interval]. Normalised:"
        " (acc − majority) / (best response − majority): 0 is the majority baseline, 1 a"
        " receiver made for that sender.",
    ]
    if command:
        lines += ["", f"Command: `{command}`."]
    lines += [
        "",
        "| method | scale | seeds | interval | sender episodes per pair | pool members of its"
        " method (as run/variant) | seconds | commit | complete |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        seconds = sum(s["train"] + s["score"] for s in r.get("seconds", {}).values())
        used = [e["used"] / e["pairs"] for e in r.get("episodes", {}).values()]
        spent = "not recorded" if not used else "/".join(f"{u:.0f}" for u in used)
        kin = pool_kin(r) or ("none" if "of_this_method" in r["pool"] else "not recorded")
        commit = r.get("provenance", {}).get("commit", "?")
        lines.append(
            f"| {r['method']['name']} | {r.get('scale', '?')} | {r['seeds']} | {_interval(r)} |"
            f" {spent} | {kin} | {seconds:.0f} | `{commit[:7]}` |"
            f" {'yes' if r.get('complete', True) else 'no: `--resume` goes on'} |"
        )
    controls = [f"`{m}`: {CONTROLS[m]}" for m in CONTROLS if any(
        r["method"]["name"] == m for r in results)]  # fmt: skip
    if controls:
        lines += ["", "Controls: " + "; ".join(controls) + "."]
    for name, t in tasks.items():
        n = t.get("rules", {}).get("n_intents", "?")
        for normalised in (False, True):
            keys = [(k, label) for k, label in COLUMNS if not normalised or k in NORMALISED]
            title = f"## {name}: N = {n}, majority {t['majority']:.3f}"
            lines += ["", title + (", normalised" if normalised else ""), ""]
            lines.append("| method | " + " | ".join(label for _, label in keys) + " |")
            lines.append("| --- |" + " --- |" * len(keys))
            for r in results:
                metrics = r["tasks"].get(name, {}).get("metrics")
                cells = []
                for k, _ in keys:
                    fig = None if metrics is None else metrics[k]
                    cells.append(cell(fig.get("normalised") if normalised and fig else fig))
                lines.append(f"| {r['method']['name']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_leaderboard(out: Path, results: list[dict], command: str | None = None) -> str:
    """Writes ``out``/table.md and table.html; returns the Markdown."""
    from mjcomm.core.checkpoint import atomic_write_bytes

    text = leaderboard_markdown(results, command)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "table.md", text.encode())
    atomic_write_bytes(out / "table.html", markdown_html(text, "mjcomm leaderboard").encode())
    return text
