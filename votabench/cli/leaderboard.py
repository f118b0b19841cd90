"""``votabench submit`` and the ``votabench leaderboard validate|verify|build|schema`` group."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

if TYPE_CHECKING:
    from rich.console import Console

DEFAULT_DIR = Path("leaderboard")
# Submission fields set by `votabench submit` options, to name the option in an error.
SUBMIT_OPTIONS = {
    f: f"--{f.replace('_', '-')}" for f in ("name", "label", "model", "method", "base_model", "notes")
}
SCHEMA_FILE = "submission.schema.json"

lb = typer.Typer(
    name="leaderboard",
    help="Validate, re-execute and render leaderboard submissions.",
    no_args_is_help=True,
)


def _console(stderr: bool = False) -> Console:
    from rich.console import Console

    return Console(highlight=False, stderr=stderr, soft_wrap=True)


def _files(files: list[Path] | None, directory: Path) -> list[Path]:
    if files:
        return files
    found = sorted((directory / "submissions").glob("*.json"))
    if not found:
        raise typer.BadParameter(f"no files given and none in {directory / 'submissions'}")
    return found


def submit(
    run_dirs: list[Path] = typer.Argument(..., help="Run directories of `votabench eval` (one per split)."),
    name: str = typer.Option(..., "--name", help="Unique id of the row, lower-case (file name)."),
    label: str | None = typer.Option(None, help="Row name in the tables (default: MODEL + METHOD)."),
    model: str | None = typer.Option(None, help="Model (default: the policy's model option or name)."),
    method: str | None = typer.Option(None, help="Method, e.g. zero-shot, ICL, SFT, D²PO."),
    base_model: str | None = typer.Option(
        None,
        "--base-model",
        help="The model a fine-tuned method started from, e.g. Qwen2-VL-7B-Instruct (recorded).",
    ),
    notes: str | None = typer.Option(None, help="Free text kept in the submission file (setup, caveats)."),
    baseline: bool = typer.Option(
        False, "--baseline", help="Mark the row as a reference point (oracle, replay, random)."
    ),
    allow_partial: bool = typer.Option(
        False,
        "--allow-partial",
        help="Submit an interrupted or limited run, marked partial (ranked after the complete rows).",
    ),
    out: Path | None = typer.Option(None, help="Output file (default: leaderboard/submissions/NAME.json)."),
    force: bool = typer.Option(False, help="Replace an existing file."),
    verify_after: bool = typer.Option(False, "--verify", help="Re-execute the written file at once."),
) -> None:
    """Build a leaderboard submission from finished runs (manifest.json, episodes.jsonl, summary.json)."""
    from pydantic import ValidationError

    from votabench.cli.failures import validation_message
    from votabench.leaderboard.checks import validate
    from votabench.leaderboard.submission import SubmissionError
    from votabench.leaderboard.submit import build_submission, write_submission

    try:
        sub = build_submission(
            run_dirs,
            name=name,
            label=label,
            model=model,
            method=method,
            base_model=base_model,
            notes=notes,
            baseline=baseline,
            allow_partial=allow_partial,
        )
    except ValidationError as e:  # a bad --name or --label: say which, in one line
        raise SubmissionError(validation_message(e, SUBMIT_OPTIONS)) from None
    report = validate(sub, name)
    if not report.ok:
        raise SubmissionError("the runs give an inconsistent submission:\n  " + "\n  ".join(report.errors))
    path = out or (DEFAULT_DIR / "submissions" / f"{name}.json")
    size = write_submission(sub, path, force=force)
    con = _console()
    for split, r in sub.splits.items():
        o = r.overall
        gc = "" if o.gc is None or o.plw_gc is None else f"  GC {o.gc:.2f}  PLW-GC {o.plw_gc:.2f}"
        con.print(f"{split}: SR {o.sr:.2f}  PL {o.pl:.2f}{gc}  ({o.n_success}/{o.n})")
    for flag in report.flags:
        con.print(f"marked {flag} (shown so on the leaderboard)", markup=False)
    if sub.provenance is not None and sub.provenance.withheld_options:
        withheld = ", ".join(sub.provenance.withheld_options)
        con.print(f"not published (names only): {withheld}", markup=False)
    con.print(f"wrote {path} ({size / 1024:.0f} KiB)", markup=False)
    if verify_after and not _verify_one(path):
        raise typer.Exit(1)


@lb.command("validate")
def validate_cmd(
    files: list[Path] | None = typer.Argument(
        None, help="Submission files (default: all in DIR/submissions)."
    ),
    directory: Path = typer.Option(DEFAULT_DIR, "--dir", help="Leaderboard directory."),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="Print failures only."),
) -> None:
    """Check schema and consistency: counts match the splits, overall = aggregate of the types, ranges."""
    from votabench.leaderboard.checks import validate
    from votabench.leaderboard.submission import SubmissionError, load_submission
    from votabench.wording import plural

    con = _console()
    failed = 0
    paths = _files(files, directory)
    for path in paths:
        try:
            sub = load_submission(path)
        except SubmissionError as e:
            failed += 1
            con.print(f"FAIL {e}", markup=False)
            continue
        report = validate(sub, str(path))
        if report.ok:
            if not quiet or report.flags:
                notes = [*report.flags]
                if report.acknowledged:
                    n_ack = len(report.acknowledged)
                    notes.append(f"{plural(n_ack, 'published inconsistency')} acknowledged")
                extra = f" ({'; '.join(notes)})" if notes else ""
                con.print(f"ok   {path}{extra}", markup=False)
            continue
        failed += 1
        con.print(f"FAIL {path}:", markup=False)
        for err in report.errors:
            con.print(f"  - {err}", markup=False)
    con.print(f"{len(paths) - failed}/{len(paths)} valid")
    if failed:
        raise typer.Exit(1)


def _verify_one(path: Path) -> bool:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from votabench.leaderboard.submission import SubmissionError, load_submission
    from votabench.leaderboard.verify import VerifyError, count_episodes, verify

    con, err = _console(), _console(stderr=True)
    try:
        sub = load_submission(path)
    except SubmissionError as e:
        con.print(f"FAIL {e}", markup=False)
        return False
    t0 = time.perf_counter()
    try:
        with Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=err,
            transient=True,
            disable=not err.is_terminal,
        ) as bar:
            task = bar.add_task(f"re-executing {sub.name}", total=count_episodes([sub]))
            result = verify(sub, on_episode=lambda: bar.advance(task))
    except VerifyError as e:
        con.print(f"FAIL {path}: {e}", markup=False)
        return False
    dt = time.perf_counter() - t0
    if result.ok:
        parts = [_scores_line(s, r) for s, r in result.recomputed.items()]
        con.print(
            f"ok   {path}: {result.n_episodes} episodes re-executed in {dt:.1f} s, scores reproduced "
            f"exactly ({'; '.join(parts)})",
            markup=False,
        )
        return True
    con.print(
        f"FAIL {path}: {len(result.differences)} difference(s) after re-executing {result.n_episodes} "
        "episodes:",
        markup=False,
    )
    for d in result.differences:
        con.print(f"  - {d}", markup=False)
    prov = sub.provenance
    if prov is not None:
        # A changed simulator is the usual cause when the file itself is untouched: say what ran it.
        from votabench._version import __version__
        from votabench.runs.records import git_commit

        now = git_commit()
        con.print(
            f"  (produced with votabench {prov.votabench_version} at commit {(prov.git_commit or '?')[:10]}; "
            f"re-executed with votabench {__version__} at commit {(now or '?')[:10]})",
            markup=False,
        )
    return False


def _scores_line(split: str, r: dict[str, Any]) -> str:
    # GC as re-executed here (never the row's claim), even for a row that claims none.
    gc = "" if r.get("gc") is None else f" GC {r['gc']:.2f} PLW-GC {r['plw_gc']:.2f}"
    return f"{split} SR {r['sr']:.2f} PL {r['pl']:.2f}{gc}"


@lb.command("verify")
def verify_cmd(
    files: list[Path] | None = typer.Argument(
        None, help="Submission files (default: the reproduced rows in DIR/submissions)."
    ),
    directory: Path = typer.Option(DEFAULT_DIR, "--dir", help="Leaderboard directory."),
) -> None:
    """Re-execute the recorded planner outputs on the symbolic backend and recompute SR/PL exactly."""
    from votabench.leaderboard.submission import SubmissionError, load_submission

    if files:
        paths = files
    else:
        paths = []
        for p in _files(None, directory):
            try:
                if load_submission(p).source != "reproduced":
                    continue
            except SubmissionError:
                pass  # _verify_one prints its one FAIL line
            paths.append(p)
    results = [_verify_one(p) for p in paths]
    if not all(results):
        raise typer.Exit(1)


@lb.command("build")
def build_cmd(directory: Path = typer.Option(DEFAULT_DIR, "--dir", help="Leaderboard directory.")) -> None:
    """Write DIR/README.md (the paper's table layout) and DIR/index.html (static, sortable)."""
    from votabench.leaderboard.build import build, scan_entries
    from votabench.leaderboard.checks import validate

    con = _console()
    entries, failed = scan_entries(directory / "submissions")
    for msg in failed:  # files that do not load: one FAIL each, and the others are still checked
        con.print(f"FAIL {msg}", markup=False)
    n_bad = len(failed)
    for e in entries:
        report = validate(e.sub, str(e.path))
        if not report.ok:
            n_bad += 1
            con.print(f"FAIL {e.path}:", markup=False)
            for err in report.errors:
                con.print(f"  - {err}", markup=False)
    if n_bad:
        con.print(
            f"refusing to build: {n_bad} of {len(entries) + len(failed)} files are invalid", markup=False
        )
        raise typer.Exit(1)
    md, page, n = build(directory)
    con.print(f"wrote {md} and {page} ({n} submissions)", markup=False)


@lb.command("schema")
def schema_cmd(
    out: Path = typer.Option(DEFAULT_DIR / "schema", help="Folder of the exported schema."),
    check: bool = typer.Option(False, help="Only check that the exported file is current (exit 1 if not)."),
) -> None:
    """Export the JSON Schema of submissions (from votabench.leaderboard.submission.Submission)."""
    from votabench.leaderboard.submission import json_schema_text

    path = out / SCHEMA_FILE
    text = json_schema_text()
    if check:
        current = path.read_text() if path.is_file() else None
        if current != text:
            _console().print(f"{path} is out of date; run `votabench leaderboard schema`", markup=False)
            raise typer.Exit(1)
        _console().print(f"{path} is current", markup=False)
        return
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    _console().print(f"wrote {path}", markup=False)


def register(app: typer.Typer) -> None:
    app.command("submit")(submit)
    app.add_typer(lb, name="leaderboard")
