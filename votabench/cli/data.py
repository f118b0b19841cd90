"""``votabench data``: download, build and inspect the pinned VoTa-Bench data."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

if TYPE_CHECKING:
    from rich.console import Console

data_app = typer.Typer(
    name="data",
    help="Download, build and inspect the pinned upstream VoTa-Bench data.",
    no_args_is_help=True,
)


def register(app: typer.Typer) -> None:
    app.add_typer(data_app, name="data")


def _console() -> Console:  # rich is imported only when a command runs
    from rich.console import Console

    return Console()


@data_app.command("download")
def download_cmd(
    base_url: Annotated[
        str | None,
        typer.Option(
            "--base-url",
            envvar="VOTABENCH_BASE_URL",
            help="Serve the files from here instead of the pinned commit's raw-file URL (a mirror).",
        ),
    ] = None,
    force: Annotated[bool, typer.Option(help="Fetch every file again, even verified ones.")] = False,
    retries: Annotated[int, typer.Option(min=0, help="Retries per file on network errors.")] = 4,
    workers: Annotated[int, typer.Option(min=1, help="Files fetched in parallel.")] = 8,
    build: Annotated[bool, typer.Option(help="Build the benchmark files after the download.")] = True,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Fetch the pinned upstream files (sha256-verified, resumable) into the cache, then build."""
    from votabench.data import paths
    from votabench.data.download import base_url as resolve_base
    from votabench.data.download import download

    console = _console()
    dest = paths.upstream_dir()
    console.print(f"Fetching the pinned files from [bold]{resolve_base(base_url)}[/] into {dest}")
    report = download(
        dest, base_url_override=base_url, force=force, retries=retries, workers=workers, progress=progress
    )
    console.print(
        f"[green]ok[/]: {len(report.downloaded)} downloaded ({report.bytes_fetched / 1e6:.2f} MB"
        f"{f', {len(report.resumed)} resumed' if report.resumed else ''}"
        f"{f', {report.retries} retries' if report.retries else ''}), "
        f"{len(report.skipped)} already present and verified."
    )
    if build:
        _build(dest, force=True, console=console)


@data_app.command("build")
def build_cmd(
    source: Annotated[
        Path | None,
        typer.Option(
            "--source",
            envvar="VOTABENCH_SOURCE",
            help="A local copy of the pinned files with their repository layout. "
            "Default: the download cache.",
        ),
    ] = None,
    force: Annotated[bool, typer.Option(help="Rebuild even if a current build exists.")] = False,
) -> None:
    """Verify a local copy of the pinned files and build the episode and scene files from it."""
    from votabench.data import paths
    from votabench.data.load import downloaded_complete, no_data_help
    from votabench.errors import DataNotFoundError

    if source is None:
        if not downloaded_complete():
            raise DataNotFoundError(no_data_help())
        source = paths.upstream_dir()
    _build(source, force=force, console=_console())


def _build(source: Path, *, force: bool, console: Any) -> None:
    from votabench.data import load, paths
    from votabench.data.build import build

    out = paths.built_dir()
    if not force and load.build_status(out) is not None:
        console.print(f"Build in {out} is current (use --force to rebuild).")
        return
    with console.status(f"Verifying and building from {source} ..."):
        report = build(Path(source).expanduser(), out)
    load._clear_caches()
    counts = ", ".join(f"{k} {v}" for k, v in report.counts.items())
    console.print(f"[green]built[/] {out}: {counts}; {len(report.anomalies)} upstream anomalies recorded")
    console.print("See them with `votabench data status --verbose`.")


@data_app.command("status")
def status_cmd(
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="List the upstream data anomalies.")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the status as JSON.")] = False,
) -> None:
    """What is downloaded, verified and built; exits 1 when no usable build exists."""
    st = collect_status()
    if as_json:
        typer.echo(json.dumps(st, indent=1))
    else:
        _print_status(st, verbose)
    raise typer.Exit(0 if st["built"]["current"] else 1)


def collect_status() -> dict[str, Any]:
    from votabench.data import load, paths
    from votabench.data.build import FORMAT_VERSION
    from votabench.data.download import base_url, partial_files
    from votabench.data.sources import UPSTREAM_COMMIT, UPSTREAM_REPO, sha256_file, source_files

    files = source_files()

    def check(root: Path) -> dict[str, Any]:
        present = verified = 0
        bad: list[str] = []
        for f in files:
            p = root / f.path
            if p.is_file():
                present += 1
                if sha256_file(p) == f.sha256:
                    verified += 1
                else:
                    bad.append(f.path)
        return {"path": str(root), "present": present, "verified": verified, "mismatched": bad}

    built = paths.built_dir()
    meta_path = built / "build.json"
    meta: dict[str, Any] | None = None
    stale_reason = None
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            stale_reason = "build.json is unreadable"
        if meta is not None and not load.is_current(meta):
            stale_reason = (
                f"format version {meta.get('format_version')} (this votabench: {FORMAT_VERSION})"
                if meta.get("format_version") != FORMAT_VERSION
                else "built from other pinned sources"
            )
    return {
        "upstream": {"repo": UPSTREAM_REPO, "commit": UPSTREAM_COMMIT, "files": len(files)},
        "home": str(paths.home()),
        "base_url": base_url(),
        "download": {**check(paths.upstream_dir()), "partial": [str(p) for p in partial_files()]},
        "source": check(source) if (source := paths.env_source()) is not None else None,
        "built": {
            "path": str(built),
            "exists": meta is not None,
            "current": meta is not None and stale_reason is None,
            "stale_reason": stale_reason,
            "meta": meta,
        },
        "offline": os.environ.get(load.OFFLINE_ENV, "") not in ("", "0", "false", "no"),
    }


def _print_status(st: dict[str, Any], verbose: bool) -> None:
    from rich.table import Table

    console = _console()
    up = st["upstream"]
    n = up["files"]
    console.print(
        f"[bold]VoTa-Bench data[/] (pinned: github.com/{up['repo']} @ {up['commit'][:12]}, {n} files)"
    )
    console.print(f"home: {st['home']}")

    t = Table(show_header=True, header_style="bold")
    t.add_column("what")
    t.add_column("where", overflow="fold")
    for col in ("present", "verified", "state"):
        t.add_column(col)
    for name, info in (("download cache", st["download"]), ("VOTABENCH_SOURCE", st["source"])):
        if info is None:
            t.add_row(name, "(not set)", "", "", "")
            continue
        ok = info["verified"] == n
        state = (
            "[green]complete[/]" if ok else "[yellow]incomplete[/]" if info["present"] else "[dim]empty[/]"
        )
        if info["mismatched"]:
            state = f"[red]{len(info['mismatched'])} mismatched[/]"
        if info.get("partial"):
            state += f" ({len(info['partial'])} partial, resumable)"
        t.add_row(name, info["path"], f"{info['present']}/{n}", f"{info['verified']}/{n}", state)
    b = st["built"]
    meta = b["meta"] or {}
    if b["current"]:
        bstate = f"[green]current[/] (format {meta['format_version']}, built {meta.get('built_at', '?')})"
    elif b["exists"] or b["stale_reason"]:
        bstate = f"[yellow]stale[/]: {b['stale_reason']}; rebuilt on next use"
    else:
        bstate = "[dim]not built[/]"
    t.add_row("built", b["path"], "", "", bstate)
    console.print(t)

    if b["current"] and meta.get("per_type"):
        _print_per_type(console, meta)
    if not b["current"]:
        if st["source"] and st["source"]["verified"] == n:
            console.print(
                "Next: `votabench data build` (VOTABENCH_SOURCE is complete) or any command that needs data."
            )
        elif st["download"]["verified"] == n:
            console.print("Next: `votabench data build` (the download cache is complete).")
        else:
            console.print(
                "Next: `votabench data download`, or `votabench data build --source DIR` with a local copy."
            )
    anomalies = meta.get("anomalies", [])
    if anomalies and not verbose:
        kinds: dict[str, int] = {}
        for a in anomalies:
            kinds[a["kind"]] = kinds.get(a["kind"], 0) + 1
        summary = ", ".join(f"{v} {k}" for k, v in kinds.items())
        console.print(f"upstream anomalies: {summary} (list them with --verbose)")
    if verbose:
        at = Table(title="Upstream data anomalies (reported, not fixed)", header_style="bold")
        at.add_column("kind", no_wrap=True)
        # Ids must stay whole (people copy them into --ids): give "where" its full width.
        at.add_column("where", no_wrap=True, min_width=max((len(a["where"]) for a in anomalies), default=5))
        at.add_column("detail", overflow="fold")
        for a in anomalies:
            at.add_row(a["kind"], a["where"], a["detail"])
        console.print(at if anomalies else "No anomalies recorded (no current build).")


def _print_per_type(console: Any, meta: dict[str, Any]) -> None:
    from rich.table import Table

    from votabench.data.models import LABEL_ORDER

    t = Table(title="Episodes per type (mean L* = mean expert plan length)", header_style="bold")
    t.add_column("split")
    for label in LABEL_ORDER:
        t.add_column(label, justify="right")
    t.add_column("total", justify="right")
    for split, stats in meta["per_type"].items():
        cells = []
        for label in LABEL_ORDER:
            s = stats.get(label, {})
            mean = s.get("mean_expert_length")
            cells.append(f"{s.get('episodes', 0)}" + (f" ({mean:.2f})" if mean is not None else ""))
        t.add_row(split, *cells, str(meta["counts"].get(split, "")))
    console.print(t)
