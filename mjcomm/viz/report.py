"""One static HTML page per run: config, results beside the baseline (and the paper), plots, clips.

``write_report(run_dir)`` builds ``run_dir/report/`` (``index.html``, PNG plots, ``clips/``)
in a temporary folder and renames it into place, so a report is never half-written. Every
reference in the page is a relative path inside ``report/``: the folder can be copied or
served as it is.
"""

from __future__ import annotations

import html
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

from mjcomm.core import seeds
from mjcomm.evaluation import paper
from mjcomm.training import run as R
from mjcomm.viz import plots

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; }
table { border-collapse: collapse; margin: .5em 0 1em; }
td, th { border: 1px solid #ccc; padding: .25em .6em; text-align: left; font-size: .92em; }
th { background: #f3f3f3; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
img.plot { max-width: 100%; border: 1px solid #eee; margin: .3em 0; }
.clips td { padding: 2px; } .clips img { width: 160px; display: block; }
.note { color: #555; font-size: .9em; }
"""


def _td(value: Any) -> str:
    if isinstance(value, float):
        return f'<td class="num">{value:.3f}</td>'
    if value is None:
        return '<td class="num">-</td>'
    return f"<td>{html.escape(str(value))}</td>"


def _table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(_td(v) for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _results_rows(summary: dict, ev: dict | None, config: dict) -> list[list[Any]]:
    base = summary["majority_baseline"]
    sp = summary["sp_accuracy"]
    rows = [["self-play (SP), mean over pairs, end of training", sum(sp) / len(sp), base, None]]
    if ev is None:
        return rows
    rows.append(["self-play (SP), mean over pairs, evaluation", ev["sp_mean"], base, None])
    rows.append([f"cross-play (CP), mean ± {ev['cp_std']:.3f} (std)", ev["cp_mean"], base, None])
    for kind in ("trajectory", "energy"):
        o = ev["observer"][kind]
        rows.append(
            [
                f"external observer, {kind} input, final, mean ± {o['final_std']:.3f} over folds",
                o["final_mean"],
                base,
                paper.paper_cell(config, kind),
            ]
        )
    rows.append(
        [
            "causal check: receivers on shuffled messages, mean",
            sum(ev["causal"]["receivers_shuffled"]) / len(ev["causal"]["receivers_shuffled"]),
            base,
            None,
        ]
    )
    return rows


CLIP_LIMIT = 10
"""A report renders every pair and every intent up to this many of each (by default)."""


def clip_selection(population_size: int, n_intents: int) -> tuple[list[int], list[int]]:
    """The pairs and intents a report renders by default: the first `CLIP_LIMIT` of each."""
    return list(range(min(population_size, CLIP_LIMIT))), list(range(min(n_intents, CLIP_LIMIT)))


def start_clips(game: Any) -> Any:
    """The gesture program of a report of the run of ``game`` (a `mjcomm.game.rules.Game`),
    compiling in the background (`mjcomm.viz.render.start_gestures`); pass it to `write_report` as
    ``gestures``."""
    from mjcomm.viz import render

    return render.start_gestures(game)


def write_report(
    run_dir: Path,
    *,
    force: bool = False,
    clips: bool = True,
    pairs: list[int] | None = None,
    intents: list[int] | None = None,
    clip_size: tuple[int, int] = (320, 240),
    camera: str = "front",
    gestures: Any = None,
) -> Path:
    """Writes ``run_dir/report/index.html`` with its plots and clips; returns its path.

    Args:
        run_dir: a complete run (summary.json); eval.json (``mjcomm eval``) adds CP, the
            observer and the energy distributions.
        force: replace an existing report.
        clips: render gesture clips (MuJoCo offscreen); False leaves them out.
        pairs, intents: which to render (default: `clip_selection`).
        gestures: the clips' rollout program built ahead (`start_clips`, for these pairs and
            intents); None builds it here.

    Raises:
        RunDirError: not a run, an unfinished run, or an existing report without ``force``.
    """
    # long: the report's parts (figures, clips, page) in the order they are written
    from mjcomm.viz import render

    run_dir = Path(run_dir)
    config = R.read_config(run_dir).to_dict()
    if not (run_dir / "summary.json").is_file():
        raise R.RunDirError(
            f"{str(run_dir)!r} is not finished (no summary.json): run mjcomm train --resume "
            f"{run_dir} first"
        )
    target = run_dir / "report"
    if target.exists() and not force:
        raise R.RunDirError(f"{str(target)!r} exists: pass --force to write the report again")
    summary = json.loads((run_dir / "summary.json").read_text())
    ev_path = run_dir / "eval.json"
    ev = json.loads(ev_path.read_text()) if ev_path.is_file() else None
    lines = R.read_metrics(run_dir)
    record = json.loads((run_dir / "config.json").read_text())
    base = summary["majority_baseline"]

    tmp = Path(tempfile.mkdtemp(dir=run_dir, prefix=".report."))
    try:
        figures = []
        plots.learning_curves({run_dir.name: lines}, base, tmp / "learning_curves.png")
        figures.append(("learning_curves.png", "SP and CP over protocol training"))
        matrix = ev["accuracy_matrix"] if ev else summary["accuracy_matrix"]
        plots.crossplay_heatmap(matrix, base, tmp / "crossplay.png")
        figures.append(("crossplay.png", "accuracy of sender i with receiver j"))
        plots.energy_over_training(lines, tmp / "energy_over_training.png")
        figures.append(("energy_over_training.png", "energy per intent over training"))
        if ev:
            plots.energy_distributions(
                ev["energy"]["mean"], ev["energy"]["std"], tmp / "energy_distributions.png"
            )
            figures.append(("energy_distributions.png", "energy distribution per intent"))

        clip_manifest = None
        if clips:
            game, params = R.load_population(run_dir)
            default_pairs, default_intents = clip_selection(
                config["population_size"], config["n_intents"]
            )
            pairs = pairs if pairs is not None else default_pairs
            intents = intents if intents is not None else default_intents
            (tmp / "clips").mkdir()
            clip_manifest = render.render_population(
                game,
                params.sender,
                pairs,
                intents,
                tmp / "clips",
                key=seeds.stream_key(config["seed"], "render"),
                width=clip_size[0],
                height=clip_size[1],
                camera=camera,
                program=gestures,
            )
        page = _page(run_dir, record, summary, ev, config, figures, clip_manifest)
        (tmp / "index.html").write_text(page)
        if target.exists():
            shutil.rmtree(target)
        tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target / "index.html"


def _page(run_dir, record, summary, ev, config, figures, clips) -> str:
    # long: the HTML page, top to bottom
    name = html.escape(run_dir.name)
    prov = record.get("provenance", {})
    curr = config["curriculum_iterations"]
    curriculum = f" after {curr} torque-curriculum iterations" if curr else ""
    parts = [
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>mjcomm: {name}"
        f"</title><style>{STYLE}</style></head><body>",
        f"<h1>mjcomm run <code>{name}</code></h1>",
        f"<p class='note'>N = {config['n_intents']} intents ({config['distribution']}), "
        f"λ = {config['energy_weight']}, receivers read the {config['receiver_input']}, "
        f"P = {config['population_size']} pairs, {config['iterations']} iterations"
        f"{curriculum}"
        f". Commit {html.escape(str(prov.get('commit', 'unknown')))}, "
        f"{html.escape(', '.join(prov.get('devices', [])))}.</p>",
        "<h2>Results</h2>",
        _table(
            ["measure", "mjcomm", "majority baseline", "paper (quoted)"],
            _results_rows(summary, ev, config),
        ),
        "<p class='note'>The majority baseline always guesses the most frequent intent. The "
        "paper's figures (Bullard et al.) are shown only where the paper reports that cell; "
        "they come from the paper's own arm and simulator, not from this run.</p>",
    ]
    if ev is None:
        parts.append(
            "<p class='note'>No eval.json: run <code>mjcomm eval</code> on this directory for "
            "cross-play, the external observer and the energy distributions.</p>"
        )
    parts.append("<h2>Self-play per pair</h2>")
    parts.append(
        _table(
            ["pair", "SP (end of training)"],
            [[i, float(x)] for i, x in enumerate(summary["sp_accuracy"])],
        )
    )
    parts.append("<h2>Plots</h2>")
    for file, caption in figures:
        parts.append(
            f"<p><img class='plot' src='{file}' alt='{html.escape(caption)}'><br>"
            f"<span class='note'>{html.escape(caption)}</span></p>"
        )
    if clips:
        parts.append("<h2>Gestures</h2>")
        parts.append(
            f"<p class='note'>{html.escape(clips['notes'])} {clips['frames']} frames at "
            f"{clips['fps']:.0f} fps, camera '{html.escape(clips['camera'])}'.</p>"
        )
        parts.append(
            "<p><video controls autoplay loop muted playsinline width='100%'>"
            "<source src='clips/grid.webm' type='video/webm'>"
            "<source src='clips/grid.mp4' type='video/mp4'></video><br>"
            "<span class='note'>rows: pairs, columns: intents "
            "(<a href='clips/grid.gif'>GIF</a>)</span></p>"
        )
        rows = []
        for a, p in enumerate(clips["pairs"]):
            cells = [f"<th>pair {p}</th>"]
            for b, i in enumerate(clips["intents"]):
                stem = f"clips/pair{p}_intent{i}"
                cells.append(
                    f"<td><a href='{stem}.webm'><img src='{stem}.gif' alt='pair {p} intent {i}'>"
                    f"</a>Φ {clips['energy'][a][b]:.3g}</td>"
                )
            rows.append("<tr>" + "".join(cells) + "</tr>")
        head = "".join(f"<th>intent {i}</th>" for i in clips["intents"])
        parts.append(f"<table class='clips'><tr><th></th>{head}</tr>{''.join(rows)}</table>")
        parts.append("<h3>Snapshot strips</h3>")
        for p in clips["pairs"]:
            parts.append(
                f"<p><img class='plot' src='clips/strip_pair{p}.png' alt='pair {p} strip'><br>"
                f"<span class='note'>pair {p}: frames 1, 6, 12, 18, 24, 30 of each intent's "
                "clip</span></p>"
            )
    parts.append("<h2>Config</h2>")
    parts.append(_table(["key", "value"], [[k, str(v)] for k, v in config.items()]))
    versions = prov.get("versions", {})
    parts.append(
        "<p class='note'>"
        + html.escape(", ".join(f"{k} {v}" for k, v in versions.items()))
        + "</p>"
    )
    parts.append("</body></html>\n")
    return "\n".join(parts)
