"""``votabench view``: one self-contained HTML page to browse the episodes of a run, or of two side by side.

The page is built from run directories alone (read by :func:`votabench.report.run.load_run`, the
report's lenient reader) and never touches the network: its CSS and script are inline (``viewer.css``,
``viewer.js`` beside this module), its Content-Security-Policy allows nothing else (no request of any
kind; images only as ``data:`` URIs), and the ``--serve`` server listens on 127.0.0.1 only.

What a record does not hold is recomputed locally: the episode's goal comes from the built episode
data, and what the model saw before each step (the text or the image of the run's ``observation``
mode) by re-executing the recorded outputs on the symbolic backend through
:func:`votabench.loop.replay.replay` (same episode, layout seed and rules), which also gives the goal
conditions at the end. A step whose re-execution disagrees with its record is marked. Without the
episode data (never downloaded here: the viewer is offline) or for a run of another backend, the page
shows the records only and says why.

Every string of a record is untrusted (a model's answer may hold markup): the data travels as JSON in
``<script type="application/json">`` blocks with ``<``, ``>`` and ``&`` escaped, and the script puts it
into the page as text only, with invisible and direction-changing characters shown as ``U+XXXX``
marks. The script runs by its hash (the policy has no ``'unsafe-inline'``), so markup that did get in
could not run a script of its own.

The table (one row per episode) is rendered from a small index at load; an episode's details (steps,
observations, images) sit in their own JSON block, parsed and rendered only when the episode is
opened, so a full run of 1,195 episodes loads fast (docs/viewer.md gives the sizes and load times).
"""

from __future__ import annotations

import base64
import hashlib
import html
import io
import json
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from votabench.errors import VotabenchError
from votabench.report.run import Run, load_run, partial_note, settings_of
from votabench.runs.records import EpisodeRecord, StepRecord
from votabench.scoring import analysis, metrics

if TYPE_CHECKING:
    from PIL.Image import Image

    from votabench.backends.base import Observation
    from votabench.data.models import Episode

MAX_RUNS = 2
LOOPBACK = "127.0.0.1"
# Colours kept in an embedded observation image: the schematic is flat-coloured, so 128 keep it
# indistinguishable from the frame the model saw at about a third of the PNG's size.
IMAGE_COLOURS = 128
# The one kind of value the script accepts for an image source (it checks the prefix too).
IMAGE_PREFIX = "data:image/png;base64,"


class ViewError(VotabenchError):
    """The runs cannot be viewed (no run directory, too many runs, a page that cannot be served)."""


# ------------------------------------------------------------------------------------------- records
def recorded_gc(rec: EpisodeRecord) -> float | None:
    """The episode's goal-condition success as its record gives it, or None when it gives none.

    Read from the record's own fields only: ``goal_conditions_met`` of ``goal_conditions_total`` (the
    counts the session records), else ``gc`` (a fraction in [0, 1]), else the share of
    ``goal_conditions`` (``{"condition", "satisfied"}`` items, the shape of
    :class:`votabench.backends.base.GoalCondition`) that hold. Older records have none of them: the
    page then takes GC from the re-execution (:func:`replayed_gc`).
    """
    met, total = getattr(rec, "goal_conditions_met", None), getattr(rec, "goal_conditions_total", None)
    if isinstance(met, int) and isinstance(total, int) and 0 <= met <= total and total > 0:
        return met / total
    extra = rec.model_extra or {}
    value = extra.get("gc")
    if isinstance(value, (int, float)) and not isinstance(value, bool) and 0 <= value <= 1:
        return float(value)
    conds = recorded_conditions(rec)
    if conds:
        return sum(ok for _, ok in conds) / len(conds)
    return None


def recorded_conditions(rec: EpisodeRecord) -> list[tuple[str, bool]] | None:
    """The goal conditions at the episode's end with whether each held, when the record lists them."""
    items = (rec.model_extra or {}).get("goal_conditions")
    if not isinstance(items, list):
        return None
    out = []
    for item in items:
        if isinstance(item, dict) and isinstance(item.get("satisfied"), bool):
            out.append((str(item.get("condition", "")), bool(item["satisfied"])))
    return out or None


def replayed_gc(rec: EpisodeRecord, conditions: Sequence[tuple[str, bool]]) -> float | None:
    """GC from the re-executed final state: the share of its goal conditions that hold; an episode
    ended by a crash or a timeout meets none (its state is not checked), as the session counts it."""
    if not conditions:
        return None
    if rec.end_reason in ("error", "timeout"):
        return 0.0
    return sum(ok for _, ok in conditions) / len(conditions)


def _cell(rec: EpisodeRecord, found: analysis.EpisodeAnalysis, gc: float | None) -> dict[str, Any]:
    """One run's cells of an episode's table row (``gc``: its goal-condition success, when known)."""
    cell: dict[str, Any] = {
        "ok": rec.success,
        "n": rec.n_outputs or len(rec.steps),
        "L": rec.L,
        "inv": metrics.n_invalid_outputs(rec),
        "end": rec.end_reason,
        "cat": [] if rec.success else sorted(found.categories, key=analysis.CATEGORIES.index),
    }
    pl = metrics.episode_pl(rec)
    if pl is not None:
        cell["pl"] = round(pl, 4)
    if gc is not None:
        cell["gc"] = round(gc, 4)
    if rec.error_kind:
        cell["ek"] = rec.error_kind
    return cell


# ---------------------------------------------------------------------------------- re-execution
@dataclass
class Replayed:
    """What re-executing one episode's recorded outputs showed: the observation before each output and
    after the last, whether each executed step agreed with its record, and the goal conditions at the
    end."""

    observations: list[Observation]
    agreed: list[bool]
    conditions: list[tuple[str, bool]]


def _data_at_hand() -> bool:
    """The episode data can be read without the network: built, or buildable from local files."""
    from votabench.data import load
    from votabench.data.paths import env_source

    return load.build_status() is not None or env_source() is not None or load.downloaded_complete()


def _episode(rec: EpisodeRecord, split: str | None) -> Episode | None:
    from votabench.data import get_episode

    try:
        return get_episode(rec.episode_id, rec.split or split)
    except (VotabenchError, KeyError, ValueError):
        return None


def replay_episode(rec: EpisodeRecord, episode: Episode, settings: dict[str, Any]) -> Replayed:
    """Re-execute ``rec``'s outputs on the symbolic backend in the run's observation mode."""
    from votabench.backends.symbolic import SymbolicBackend
    from votabench.loop.replay import output_of, replay

    mode = str(settings.get("observation") or "text")
    backend = SymbolicBackend(rules=settings.get("rules", "reference"), observation=mode)
    seen: list[Observation] = []
    agreed: list[bool] = []

    def at_reset(session: Any) -> None:
        seen.append(session.observation)

    def after(session: Any, stepped: Any) -> None:
        step = rec.steps[stepped.record.index]
        seen.append(stepped.observation)
        agreed.append(stepped.record.success == step.success or metrics.is_invalid_step(step))

    end = rec.end_reason if rec.end_reason in ("error", "timeout") else None
    replay(
        backend,
        episode,
        [output_of(s) for s in rec.steps],
        rules=backend.rules,
        seed=rec.seed,
        end=end,
        on_reset=at_reset,
        on_step=after,
        strict=False,
    )
    report = backend.goal_report()
    return Replayed(seen, agreed, [(c.condition, c.satisfied) for c in report.conditions])


def image_uri(image: Image) -> str:
    """An observation image as a ``data:`` URI (a PNG of :data:`IMAGE_COLOURS` colours)."""
    buf = io.BytesIO()
    image.convert("RGB").quantize(IMAGE_COLOURS).save(buf, format="PNG")
    return IMAGE_PREFIX + base64.b64encode(buf.getvalue()).decode("ascii")


def _observed(obs: Observation | None, previous: Observation | None) -> dict[str, Any]:
    """What the page shows of one observation: its text (``same`` when it repeats the one before) and
    its image."""
    out: dict[str, Any] = {}
    if obs is None:
        return out
    if obs.visible_text is not None:
        if previous is not None and previous.visible_text == obs.visible_text:
            out["same"] = True
        else:
            out["obs"] = obs.visible_text
    if obs.image is not None:
        out["img"] = image_uri(obs.image)
    return out


# --------------------------------------------------------------------------------------- details
def _step(step: StepRecord, errors: list[analysis.StepError]) -> dict[str, Any]:
    d: dict[str, Any] = {"i": step.index, "step": step.step, "kind": step.kind, "ok": step.success}
    for key, value in (
        ("raw", step.raw),
        ("msg", step.message),
        ("fb", step.feedback),
        ("reason", step.reason),
        ("cat", step.category),
        ("perr", step.policy_error),
    ):
        if value:
            d[key] = value
    if step.policy_meta:
        d["meta"] = step.policy_meta
    if step.policy_s is not None:
        d["s"] = round(step.policy_s, 4)
    if errors:
        d["err"] = [[e.category, e.reason] for e in errors]
    return d


def episode_detail(
    rec: EpisodeRecord,
    found: analysis.EpisodeAnalysis,
    replayed: Replayed | None,
    note: str | None,
) -> dict[str, Any]:
    """One run's part of an episode's details: its steps with what the model saw before each, the end
    and the goal conditions."""
    by_step: dict[int, list[analysis.StepError]] = {}
    for e in found.errors:
        by_step.setdefault(e.index, []).append(e)
    steps = [_step(s, by_step.get(k, [])) for k, s in enumerate(rec.steps)]
    out: dict[str, Any] = {
        "ok": rec.success,
        "end": rec.end_reason,
        "n": rec.n_outputs or len(rec.steps),
        "L": rec.L,
        "steps": steps,
        "fail": rec.goal_failures,
        "answers": any(s.raw is not None for s in rec.steps),
        "seed": rec.seed,
    }
    if rec.expert_length is not None:
        out["Lx"] = rec.expert_length
    if rec.error:
        out["error"] = rec.error
    if rec.error_kind:
        out["ek"] = rec.error_kind
    episode_errors = [[e.category, e.reason] for e in by_step.get(-1, [])]
    if episode_errors:
        out["err"] = episode_errors
    conds = recorded_conditions(rec)
    if conds is not None:
        out["rconds"] = conds
    gc = recorded_gc(rec)
    if gc is None and replayed is not None:
        gc = replayed_gc(rec, replayed.conditions)
        if gc is not None:
            out["gc_replayed"] = True
    if gc is not None:
        out["gc"] = round(gc, 4)
    if note:
        out["note"] = note
    if replayed is not None:
        obs = replayed.observations
        for k, d in enumerate(steps):
            if k < len(obs):
                d.update(_observed(obs[k], obs[k - 1] if k else None))
            if k < len(replayed.agreed) and not replayed.agreed[k]:
                d["differs"] = True
        if len(obs) > len(steps):  # the observation after the last executed output
            out["final"] = _observed(obs[len(steps)], obs[len(steps) - 1] if steps else None)
        if len(obs) < len(steps) + 1:
            out["note"] = (
                f"re-execution ended after {max(len(obs) - 1, 0)} of {len(steps)} outputs; the later "
                "steps have no observation"
            )
        out["conds"] = replayed.conditions
    return out


# ------------------------------------------------------------------------------------------- page
@dataclass
class ViewRun:
    """One run of the page, as read and as shown in its header."""

    run: Run
    name: str
    notes: list[str] = field(default_factory=list)

    @property
    def settings(self) -> dict[str, Any]:
        return settings_of(self.run.manifest)

    def header(self) -> dict[str, Any]:
        s = self.settings
        summary = metrics.summarize(self.run.records)
        return {
            "name": self.name,
            "policy": str(s.get("policy", "?")),
            "split": str(s.get("split", "?")),
            "observation": str(s.get("observation", "?")),
            "backend": str(s.get("backend", "?")),
            "rules": str(s.get("rules", "?")),
            "n": summary["n_episodes"],
            "n_success": summary["n_success"],
            "sr": summary["sr"],
            "pl": summary["pl"],
            "notes": self.notes,
        }


@dataclass
class Page:
    """A built page: its HTML, and what it holds."""

    html: str
    n_episodes: int
    n_runs: int
    n_replayed: int
    n_images: int

    @property
    def size(self) -> int:
        return len(self.html.encode("utf-8"))


def _names(runs: Sequence[Run]) -> list[str]:
    """Each run's name: its folder's name, with its parent's where two share one."""
    names = [r.path.name or str(r.path) for r in runs]
    if len(set(names)) < len(names):
        names = [f"{r.path.parent.name}/{r.path.name}" for r in runs]
    if len(set(names)) < len(names):
        names = [f"{n} ({k + 1})" for k, n in enumerate(names)]
    return names


def _notes(run: Run) -> list[str]:
    notes = []
    if run.partial:
        notes.append(f"partial run: {partial_note(run)}")
    if run.bad_lines:
        notes.append(f"skipped {len(run.bad_lines)} unreadable line(s) of episodes.jsonl")
    if run.outside:
        notes.append(f"skipped {len(run.outside)} record(s) of episodes the run did not select")
    if not run.records:
        notes.append("the run has no finished episodes yet")
    return notes


def load_runs(run_dirs: Sequence[Path]) -> list[ViewRun]:
    """The runs to view (one or two), read leniently as ``votabench report`` reads them."""
    if not run_dirs:
        raise ViewError("give a run directory (or two, to see them side by side)")
    if len(run_dirs) > MAX_RUNS:
        raise ViewError(f"give at most {MAX_RUNS} run directories (got {len(run_dirs)})")
    try:
        runs = [load_run(Path(d)) for d in run_dirs]
    except VotabenchError as e:
        raise ViewError(str(e)) from None
    return [ViewRun(r, n, _notes(r)) for r, n in zip(runs, _names(runs), strict=True)]


def _order(runs: Sequence[ViewRun]) -> list[str]:
    """Episode ids in the order of the first run's selection (else its records), then the others'."""
    seen: dict[str, None] = {}
    for v in runs:
        ids = v.run.manifest.get("episode_ids")
        recorded = {r.episode_id for r in v.run.records}
        if isinstance(ids, list):
            seen.update((i, None) for i in ids if isinstance(i, str) and i in recorded)
        seen.update((r.episode_id, None) for r in v.run.records)
    return list(seen)


def _replay_note(v: ViewRun, data_ok: bool) -> str | None:
    backend = v.settings.get("backend", "symbolic")
    if backend != "symbolic":
        return f"no observations: the run used the {backend} backend, and only symbolic runs are re-executed"
    if not data_ok:
        return (
            "no goal and no observations: the episode data is not built here (`votabench data build` "
            "builds it offline from a local copy of the upstream files)"
        )
    return None


def _json_block(value: Any) -> str:
    """``value`` as JSON that is safe inside ``<script type="application/json">``: no ``<``, ``>`` or ``&``
    (so no ``</script>`` or ``<!--``), and no line separators that older parsers mind."""
    text = json.dumps(value, ensure_ascii=False, separators=(",", ":"), allow_nan=False)
    for ch, esc in (("&", "\\u0026"), ("<", "\\u003c"), (">", "\\u003e")):
        text = text.replace(ch, esc)
    return text.replace("\u2028", "\\u2028").replace("\u2029", "\\u2029")


def _asset(name: str) -> str:
    text = resources.files("votabench.report").joinpath(name).read_text(encoding="utf-8")
    if "</" in text or "<!--" in text:  # would end the inline element early
        raise AssertionError(f"{name} holds '</' or '<!--', which cannot be inlined")
    return text


def _csp_hash(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode() + "'"


def build_page(
    run_dirs: Sequence[Path],
    *,
    observations: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> Page:
    """The viewer page of one or two run directories. ``observations=False`` skips re-execution (no
    goal conditions, observations or images: a smaller page, built at once). ``progress(done, total)``
    is called after each episode of each run."""
    runs = load_runs(run_dirs)
    order = _order(runs)
    data_ok = _data_at_hand()
    by_id = [{r.episode_id: r for r in v.run.records} for v in runs]
    replays: list[bool] = []  # per run: are its episodes re-executed
    for v in runs:
        why_not = _replay_note(v, data_ok) if observations else "observations left out (--no-observations)"
        if why_not:
            v.notes.append(why_not)
        replays.append(why_not is None)

    rows: list[dict[str, Any]] = []
    details: list[str] = []
    total, done, n_replayed, n_images = sum(len(m) for m in by_id), 0, 0, 0
    for eid in order:
        recs = [m.get(eid) for m in by_id]
        first = next(r for r in recs if r is not None)
        episode = _episode(first, runs[0].settings.get("split")) if data_ok else None
        goal = str((first.model_extra or {}).get("instruction") or (episode.instruction if episode else ""))
        rows.append({"id": eid, "t": metrics.type_label(first), "sc": first.scene, "g": goal, "r": []})
        detail: dict[str, Any] = {"id": eid, "goal": goal, "seed": first.seed, "runs": []}
        for v, rec, replays_run in zip(runs, recs, replays, strict=True):
            if rec is None:
                rows[-1]["r"].append(None)
                detail["runs"].append(None)
                continue
            found = analysis.classify_episode(rec)
            replayed, note = None, None
            if replays_run and episode is None:
                note = "no observations: the episode is not in the built data"
            elif replays_run and episode is not None:
                replayed = replay_episode(rec, episode, v.settings)
                n_replayed += 1
                if replayed.observations and "objects" not in detail:
                    detail["objects"] = list(replayed.observations[0].object_words)
            part = episode_detail(rec, found, replayed, note)
            rows[-1]["r"].append(_cell(rec, found, part.get("gc")))
            n_images += sum("img" in s for s in part["steps"]) + ("img" in part.get("final", {}))
            detail["runs"].append(part)
            done += 1
            if progress is not None:
                progress(done, total)
        details.append(_json_block(detail))

    headers = [v.header() for v in runs]
    for k, head in enumerate(headers):  # the run's GC: the mean over its episodes, when each has one
        gcs = [r["r"][k].get("gc") for r in rows if r["r"][k] is not None]
        if gcs and all(g is not None for g in gcs) and len(gcs) == len(runs[k].run.records):
            head["gc"] = round(100 * sum(gcs) / len(gcs), 2)
    index = {
        "runs": headers,
        "gc": any(c is not None and "gc" in c for r in rows for c in r["r"]),
        "categories": list(analysis.CATEGORIES),
        "category_titles": analysis.CATEGORY_TITLES,
        "rows": rows,
    }
    title = "votabench view: " + " vs ".join(v.name for v in runs)
    return Page(_render(title, _json_block(index), details), len(rows), len(runs), n_replayed, n_images)


def _render(title: str, index: str, details: Sequence[str]) -> str:
    css, js = _asset("viewer.css"), _asset("viewer.js")
    csp = (
        "default-src 'none'; img-src data:; "
        f"style-src {_csp_hash(css)}; script-src {_csp_hash(js)}; "
        "base-uri 'none'; form-action 'none'"
    )

    def parts() -> Iterator[str]:
        yield (
            '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta http-equiv="Content-Security-Policy" content="{csp}">\n'
            '<meta name="referrer" content="no-referrer">\n'
            '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{html.escape(title)}</title>\n<style>{css}</style>\n</head>\n<body>\n"
            '<noscript><p class="noscript">This page needs JavaScript to show the episodes.</p></noscript>\n'
            f'<script type="application/json" id="vb-index">{index}</script>\n'
            f"<script>{js}</script>\n"
        )
        for k, d in enumerate(details):
            yield f'<script type="application/json" id="ep-{k}">{d}</script>\n'
        yield "</body>\n</html>\n"

    return "".join(parts())


def write_page(page: Page, out: Path) -> Path:
    """Write the page to ``out`` (atomically: a reader never sees half a page)."""
    from votabench.io import atomic_write_text

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, page.html)
    return out


# ------------------------------------------------------------------------------------------ serve
def make_server(page: Page, port: int = 0) -> ThreadingHTTPServer:
    """A server of the page at ``/`` on 127.0.0.1 only (``port`` 0: a free one); anything else is 404.
    Call ``serve_forever()`` on it, and ``server_close()`` when done."""
    body = page.html.encode("utf-8")
    csp = page.html.split('http-equiv="Content-Security-Policy" content="', 1)[1].split('"', 1)[0]

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            if self.path.split("?", 1)[0] not in ("/", "/index.html"):
                self.send_error(404)
                return
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Content-Security-Policy", csp)
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: Any) -> None:  # quiet: the CLI says where it serves
            return None

    try:
        return ThreadingHTTPServer((LOOPBACK, port), Handler)
    except OSError as e:
        raise ViewError(f"cannot serve on {LOOPBACK}:{port}: {e.strerror or e}") from None


def serve_in_thread(page: Page, port: int = 0) -> tuple[ThreadingHTTPServer, threading.Thread]:
    """The page served from a daemon thread (for tests and notebooks); ``server.shutdown()`` stops it."""
    server = make_server(page, port)
    thread = threading.Thread(target=server.serve_forever, name="votabench-view", daemon=True)
    thread.start()
    return server, thread


__all__ = [
    "IMAGE_PREFIX",
    "LOOPBACK",
    "Page",
    "Replayed",
    "ViewError",
    "ViewRun",
    "build_page",
    "episode_detail",
    "image_uri",
    "load_runs",
    "make_server",
    "recorded_conditions",
    "recorded_gc",
    "replay_episode",
    "replayed_gc",
    "serve_in_thread",
    "write_page",
]
