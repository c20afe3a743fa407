"""Benchmark results as files and tables: results.json (its schema, reading and writing),
results.md and index.html (`markdown_html`, which the leaderboard's page uses too), and the
comparison of two methods' results (`mjcomm benchmark compare`). Nothing here trains or
scores; `mjcomm.zs.benchmark` does."""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

from mjcomm.evaluation import stats
from mjcomm.evaluation.stats import INTERVAL

SCHEMA_VERSION = 1
METRICS = (
    "sp",
    "cp",
    "cp_to_pool",
    "cp_from_pool",
    "observer_trajectory_on_method",
    "observer_energy_on_method",
    "observer_trajectory_on_pool",
    "observer_energy_on_pool",
    "causal_shuffled_sp",
    "energy_spearman",
)
"""Per-seed figures of every task, in results order (see the module docstring)."""
NORMALISED = METRICS[:8]
"""The accuracies that are also reported normalised by the best response."""


class BenchmarkError(ValueError):
    """Bad benchmark input (one-line message)."""


LABELS = {
    "sp": "SP",
    "cp": "CP (within)",
    "cp_to_pool": "CP: senders -> pool receivers",
    "cp_from_pool": "CP: pool senders -> receivers",
    "observer_trajectory_on_method": "observer (trajectory), pool-trained, on the method",
    "observer_energy_on_method": "observer (energy), pool-trained, on the method",
    "observer_trajectory_on_pool": "observer (trajectory), method-trained, on the pool",
    "observer_energy_on_pool": "observer (energy), method-trained, on the pool",
    "causal_shuffled_sp": "causal check: SP with shuffled messages",
    "energy_spearman": "energy order: Spearman with frequency rank",
}


def _number(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.3f}"


def cell(figure: dict | None) -> str:
    """'IQM [lo, hi]' of one figure: '—' for none (a task not scored), 'n/a' for no value
    (NaN in memory, null in results.json)."""
    if figure is None:
        return "—"
    if figure.get("iqm") is None or not math.isfinite(figure["iqm"]):
        return "n/a"
    lo, hi = figure.get("ci95") or (None, None)
    return f"{_number(figure['iqm'])} [{_number(lo)}, {_number(hi)}]"


def results_markdown(results: dict) -> str:
    """results.md: one table per task (IQM over seeds [bootstrap 95% CI]), raw and normalised."""
    r = results
    lines = [
        f"# {r['method']['name']} on {r['suite']} (scale {r['scale']}, {r['seeds']} seeds)"
        + ("" if r.get("complete", True) else " — incomplete: `--resume` goes on"),
        "",
        f"Method `{r['method']['spec']}`; suite hash `{r['suite_hash']}`;"
        f" pool `{r['pool']['path']}`"
        f" (SHA-256 `{r['pool']['hash'][:16]}`); commit `{r['provenance']['commit']}`;"
        f" devices {', '.join(r['provenance']['devices'])}.",
        "",
        f"Figures: interquartile mean over {r['seeds']} seeds (the mean below 4)"
        f" [{INTERVAL}, 95%]. Normalised: (acc - majority) / (best response - majority).",
    ]
    kin = pool_kin(r)
    if kin:
        lines += [
            "",
            f"Pool members made by this method, as run here / with settings or rules of their"
            f" own: {kin}. Their figures are part of every figure against the pool.",
        ]
    for name, t in r["tasks"].items():
        m = t["metrics"]
        lines += [
            "",
            f"## {name}: N = {t['rules']['n_intents']}, P = {t['population_size']},"
            f" majority {t['majority']:.3f}",
            "",
            "| figure | accuracy | normalised |",
            "| --- | --- | --- |",
        ]
        for k in METRICS:
            norm = cell(m[k]["normalised"]) if "normalised" in m[k] else ""
            lines.append(f"| {LABELS[k]} | {cell(m[k])} | {norm} |")
        sem = ", ".join(f"{x:.3f}" for x in m["cp"]["sem_per_seed"])
        lines += [
            "",
            f"CP s.e.m. per seed (jackknife over pairs): {sem}. Best response: method senders"
            f" {t['best_response_method']:.3f}, pool senders {t['best_response_pool']:.3f}"
            f" (reading the trajectory); {t.get('best_response_energy_method', float('nan')):.3f}"
            f" and {t.get('best_response_energy_pool', float('nan')):.3f} (reading the energy:"
            " the energy observers' ceiling)."
            f" Seconds: train {r['seconds'][name]['train']}, score {r['seconds'][name]['score']}."
            + _episodes_line(r.get("episodes", {}).get(name)),
        ]
    return "\n".join(lines) + "\n"


def pool_kin(results: dict) -> str:
    """'n2 0/1, n5 0/1, ...': per task, the pool's members made by the results' method, as run
    / variants ('' when the results record none of them, or predate the record)."""
    kin = results["pool"].get("of_this_method") or {}
    if not any(k["as_run"] or k["variant"] for k in kin.values()):
        return ""
    return ", ".join(f"{t} {k['as_run']}/{k['variant']}" for t, k in kin.items())


def _episodes_line(episodes: dict | None) -> str:
    """The budget sentence of a task's section ('' for results written before the count)."""
    if episodes is None:
        return ""
    used = episodes["used"] / episodes["pairs"]
    return f" Sender episodes per pair: {used:.0f} used of a budget of {episodes['budget']}."


def results_html(results: dict) -> str:
    """index.html: the results tables as a static page (no scripts)."""
    return markdown_html(results_markdown(results), "mjcomm benchmark")


def _inline(text: str) -> str:
    """One line's text as HTML: escaped, with `code` spans."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def markdown_html(markdown: str, title: str) -> str:
    """A static page (no scripts) of the Markdown these modules write: '# ' and '## ' headings,
    paragraphs of one line, and tables whose first row (the one before '| ---') is the header."""
    lines = markdown.splitlines()
    out, in_table = [], False
    for i, line in enumerate(lines):
        if line.startswith("| ---"):
            continue
        if line.startswith("|"):
            if not in_table:
                out.append("<table>")
                in_table = True
            header = i + 1 < len(lines) and lines[i + 1].startswith("| ---")
            tag = "th" if header else "td"
            cells = [_inline(c.strip()) for c in line.strip().strip("|").split("|")]
            out.append("<tr>" + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>")
            continue
        if in_table:
            out.append("</table>")
            in_table = False
        if line.startswith("# "):
            out.append(f"<h1>{_inline(line[2:])}</h1>")
        elif line.startswith("## "):
            out.append(f"<h2>{_inline(line[3:])}</h2>")
        elif line:
            out.append(f"<p>{_inline(line)}</p>")
    if in_table:
        out.append("</table>")
    style = (
        "body{font-family:sans-serif;max-width:80em;margin:2em auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:.3em .6em}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body>\n" + "\n".join(out) + "\n</body></html>\n"
    )


def read_results(path: Path) -> dict:
    """A results.json (or the folder holding one), checked against the schema.

    Raises:
        BenchmarkError: missing, not JSON, or not a results.json of this schema.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "results.json"
    try:
        results = json.loads(path.read_text())
    except FileNotFoundError:
        raise BenchmarkError(f"{str(path)!r} does not exist: give a results.json") from None
    except (OSError, ValueError) as e:
        raise BenchmarkError(f"{str(path)!r} is not a results.json ({type(e).__name__})") from None
    if not isinstance(results, dict) or results.get("schema_version") != SCHEMA_VERSION:
        raise BenchmarkError(
            f"{str(path)!r}: not a results.json of schema version {SCHEMA_VERSION}"
        )
    for key in ("suite_hash", "pool", "tasks", "seed", "seeds", "method"):
        if key not in results:
            raise BenchmarkError(f"{str(path)!r}: results.json without {key!r}")
    return results


def compare_results(a: dict, b: dict) -> dict:
    """Method B against method A, task by task and figure by figure
    (`mjcomm.evaluation.stats.compare`): the difference of the IQMs with a BCa 95% interval and the
    probability of improvement. Paired by seed when both ran the same root seed, seeds and
    population sizes (population s of each trained from the same keys and scored on the same draws).

    Raises:
        BenchmarkError: the two were run on other suites or against other pools.
    """

    if a["suite_hash"] != b["suite_hash"]:
        raise BenchmarkError(
            f"the results are of different suites ({a.get('suite')} {a['suite_hash']}, "
            f"{b.get('suite')} {b['suite_hash']}): compare results of one suite"
        )
    if a["pool"]["hash"] != b["pool"]["hash"]:
        raise BenchmarkError(
            "the results were scored against different pools: compare results of one pool"
        )
    tasks = {}
    for name in a["tasks"]:
        if name not in b["tasks"]:
            continue
        ta, tb = a["tasks"][name], b["tasks"][name]
        paired = (
            a["seed"] == b["seed"]
            and a["seeds"] == b["seeds"]
            and ta["population_size"] == tb["population_size"]
        )
        figures = {}
        for k in METRICS:
            figures[k] = stats.compare(
                ta["metrics"][k]["per_seed"], tb["metrics"][k]["per_seed"], paired
            )
            if k in NORMALISED:
                figures[k + "_normalised"] = stats.compare(
                    ta["metrics"][k]["normalised"]["per_seed"],
                    tb["metrics"][k]["normalised"]["per_seed"],
                    paired,
                )
        tasks[name] = {"paired": paired, "majority": ta["majority"], "figures": figures}
    if not tasks:
        raise BenchmarkError("the results share no task")
    return {
        "a": a["method"]["name"],
        "b": b["method"]["name"],
        "suite": a.get("suite"),
        "interval": INTERVAL,
        "tasks": tasks,
    }


def compare_markdown(comparison: dict) -> str:
    """The comparison as Markdown: one table per task."""
    c = comparison
    lines = [
        f"# {c['b']} (B) against {c['a']} (A) on {c['suite']}",
        "",
        f"B − A: difference of the interquartile means [{c['interval']}, 95%];"
        " P(B > A): the chance that a seed of B beats a seed of A (ties count half).",
    ]

    fmt = _number
    for name, t in c["tasks"].items():
        how = "paired by seed" if t["paired"] else "unpaired (other seeds)"
        lines += [
            "",
            f"## {name} ({how}; majority {t['majority']:.3f})",
            "",
            "| figure | A | B | B − A [95%] | P(B > A) | seeds |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for k, f in t["figures"].items():
            base = k.removesuffix("_normalised")
            label = LABELS[base] + (", normalised" if k != base else "")
            lo, hi = f["ci95"]
            lines.append(
                f"| {label} | {fmt(f['a'])} | {fmt(f['b'])} | {fmt(f['difference'])}"
                f" [{fmt(lo)}, {fmt(hi)}] | {fmt(f['probability_of_improvement'])} | {f['n']} |"
            )
    return "\n".join(lines) + "\n"


def schema() -> dict:
    """The JSON Schema of results.json."""
    return json.loads((Path(__file__).parent / "results.schema.json").read_text())


def json_ready(x: Any) -> Any:
    """``x`` with every non-finite float as None (JSON has no NaN), through dicts and lists."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_ready(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_ready(v) for v in x]
    return x


def write_results(out: Path, results: dict) -> None:
    """Writes results.json (NaN as null), results.md and index.html into ``out``."""
    from mjcomm.core.checkpoint import atomic_write_bytes

    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(json_ready(results), indent=1) + "\n"
    atomic_write_bytes(out / "results.json", text.encode())
    atomic_write_bytes(out / "results.md", results_markdown(results).encode())
    atomic_write_bytes(out / "index.html", results_html(results).encode())
