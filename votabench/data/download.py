"""Download the pinned upstream files into the cache, verified, atomically and resumably.

Each file is fetched from ``<base URL>/<repository path>`` (default: the raw-file URL of the pinned
commit; ``$VOTABENCH_BASE_URL`` or ``base_url=`` override it, e.g. for a mirror or a loopback test
server) into ``<path>.part`` beside its final place. Only a file whose sha256 equals the pinned one is
renamed to its final name, so a file under its real name has always been verified; a corrupt download
is deleted, never kept. An interrupted transfer leaves the ``.part`` file, and the next run resumes it
with an HTTP Range request (servers that ignore Range simply send the whole file again).

Only the standard library is used (``urllib``), so the core stays free of HTTP client dependencies.
"""

from __future__ import annotations

import contextlib
import http.client
import os
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from votabench.data.paths import upstream_dir
from votabench.data.sources import UPSTREAM_COMMIT, UPSTREAM_REPO, SourceFile, sha256_file, source_files
from votabench.errors import DataIntegrityError, VotabenchError
from votabench.wording import opt

DEFAULT_BASE_URL = f"https://raw.githubusercontent.com/{UPSTREAM_REPO}/{UPSTREAM_COMMIT}"
BASE_URL_ENV = "VOTABENCH_BASE_URL"
PART_SUFFIX = ".part"
CHUNK = 1 << 16
# Transient HTTP statuses worth retrying; any other error status is final (a 404 will not heal).
RETRY_STATUSES = frozenset({408, 425, 429, 500, 502, 503, 504})


class DownloadError(VotabenchError):
    """A pinned file could not be fetched (HTTP error, network failure after all retries)."""


class NetworkError(DownloadError):
    """The server stayed unreachable or kept breaking connections through every retry."""


class _Cancelled(Exception):
    """The user interrupted the download; the .part file stays for a resume."""


class _Transient(Exception):
    """A failure that a retry may fix; ``partial`` says whether bytes were kept for a resume."""


@dataclass
class DownloadReport:
    dest: Path
    base_url: str
    downloaded: list[str] = field(default_factory=list)  # fetched and verified in this run
    skipped: list[str] = field(default_factory=list)  # already present with the pinned hash
    resumed: list[str] = field(default_factory=list)  # continued from a partial file
    bytes_fetched: int = 0
    retries: int = 0
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def add(self, **counts: int) -> None:
        """Thread-safe increments (files are fetched in parallel)."""
        with self._lock:
            for name, n in counts.items():
                setattr(self, name, getattr(self, name) + n)


def base_url(override: str | None = None) -> str:
    return (override or os.environ.get(BASE_URL_ENV) or DEFAULT_BASE_URL).rstrip("/")


def file_url(base: str, f: SourceFile) -> str:
    return f"{base}/{urllib.parse.quote(f.path)}"


def _user_agent() -> str:
    from votabench._version import __version__

    return f"votabench/{__version__} (+https://github.com/{UPSTREAM_REPO})"


@contextlib.contextmanager
def _dir_lock(dest: Path) -> Iterator[None]:
    """Serialise concurrent downloads into the same cache (two processes would fight over .part files)."""
    dest.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # Windows: no advisory locks; concurrent downloads are the user's choice there
        yield
        return
    with open(dest / ".download.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _fetch_once(
    url: str,
    part: Path,
    timeout: float,
    on_bytes: Callable[[int], None],
    cancel: threading.Event | None = None,
) -> bool:
    """One HTTP attempt into ``part`` (appending when resuming). Returns whether it resumed.

    Raises ``_Transient`` for failures a retry may fix and ``DownloadError`` for final ones.
    """
    offset = part.stat().st_size if part.exists() else 0
    req = urllib.request.Request(url, headers={"User-Agent": _user_agent(), "Accept-Encoding": "identity"})
    if offset:
        req.add_header("Range", f"bytes={offset}-")
    try:
        resp = urllib.request.urlopen(req, timeout=timeout)
    except urllib.error.HTTPError as e:
        e.close()
        if e.code == 416 and offset:  # our partial file is already complete (or longer than the file)
            return True
        if e.code in RETRY_STATUSES:
            raise _Transient(f"HTTP {e.code} {e.reason}") from None
        raise DownloadError(f"HTTP {e.code} {e.reason} for {url}") from None
    except (urllib.error.URLError, OSError, http.client.HTTPException) as e:
        reason = getattr(e, "reason", e)
        raise _Transient(f"{type(e).__name__}: {reason}") from None
    with resp:
        resumed = offset > 0 and resp.status == 206
        if resumed and not _range_starts_at(resp.headers.get("Content-Range"), offset):
            part.unlink(missing_ok=True)  # a 206 for other bytes than asked for: trust nothing kept
            raise _Transient(
                f"server answered Range bytes={offset}- with {resp.headers.get('Content-Range')!r}"
            )
        if offset and not resumed:  # the server ignored Range: start over
            offset = 0
        expected = resp.headers.get("Content-Length")
        remaining = int(expected) if expected and expected.isdigit() else None
        got = 0
        try:
            fh = open(part, "ab" if resumed else "wb")  # noqa: SIM115 (a with-block follows at once)
        except OSError as e:
            raise DownloadError(f"cannot write {part}: {e}") from None
        with fh:
            while True:
                if cancel is not None and cancel.is_set():
                    raise _Cancelled()
                try:
                    block = resp.read(CHUNK)
                except (OSError, http.client.HTTPException) as e:
                    where = f"connection broken after {offset + got} bytes"
                    raise _Transient(f"{where} ({type(e).__name__}: {e})") from None
                if not block:
                    break
                try:
                    fh.write(block)
                except OSError as e:
                    raise DownloadError(f"cannot write {part}: {e}") from None
                got += len(block)
                on_bytes(len(block))
        # http.client returns b"" (no exception) when the peer closes early: compare with Content-Length.
        if remaining is not None and got < remaining:
            raise _Transient(f"connection closed after {offset + got} of {offset + remaining} bytes")
    return resumed


def _range_starts_at(content_range: str | None, offset: int) -> bool:
    """``bytes 100-4999/5000`` starts at 100."""
    if not content_range or not content_range.startswith("bytes "):
        return False
    first = content_range[len("bytes ") :].split("-", 1)[0]
    return first.isdigit() and int(first) == offset


def fetch_file(
    f: SourceFile,
    dest: Path,
    base: str,
    *,
    retries: int = 4,
    backoff: float = 0.5,
    timeout: float = 30.0,
    on_bytes: Callable[[int], None] = lambda n: None,
    report: DownloadReport | None = None,
    cancel: threading.Event | None = None,
) -> None:
    """Fetch one pinned file to ``dest/<path>``, verified; raise a clear error when that is impossible."""
    final = dest / f.path
    part = final.with_name(final.name + PART_SUFFIX)
    final.parent.mkdir(parents=True, exist_ok=True)
    url = file_url(base, f)
    attempt = 0
    fresh_failures = 0
    while True:
        try:
            resumed = _fetch_once(url, part, timeout, on_bytes, cancel)
        except DownloadError as e:
            raise DownloadError(f"{f.path}: {e}") from None
        except _Transient as e:
            attempt += 1
            if attempt > retries:
                kept = part.stat().st_size if part.exists() else 0
                hint = (
                    f"; {kept} bytes are kept in {part.name} and the next `votabench data download` resumes"
                    if kept
                    else ""
                )
                raise NetworkError(
                    f"{f.path}: download failed after {attempt} attempts ({e}) from {url}{hint}"
                ) from None
            if report is not None:
                report.add(retries=1)
            delay = backoff * 2 ** (attempt - 1)
            if cancel is not None:
                if cancel.wait(delay):
                    raise _Cancelled() from None
            else:
                time.sleep(delay)
            continue
        digest = sha256_file(part)
        if digest == f.sha256:
            os.replace(part, final)  # atomic: the final name only ever holds verified bytes
            if report is not None:
                report.add(bytes_fetched=final.stat().st_size)
                report.downloaded.append(f.path)  # list.append is atomic
                if resumed:
                    report.resumed.append(f.path)
            return
        part.unlink(missing_ok=True)
        if resumed and fresh_failures == 0:
            # The kept bytes may be what was wrong (a file changed under a resume): retry once from 0.
            fresh_failures += 1
            continue
        raise DataIntegrityError(
            f"{f.path}: sha256 mismatch after download from {url}: expected {f.sha256}, got {digest}; "
            "the file was deleted (nothing corrupt is kept). The server or a proxy sends other bytes than "
            f"the pinned commit; check {opt('--base-url', 'base_url')} / $VOTABENCH_BASE_URL."
        )


def is_verified(dest: Path, f: SourceFile) -> bool:
    p = dest / f.path
    return p.is_file() and sha256_file(p) == f.sha256


def download(
    dest: Path | None = None,
    *,
    base_url_override: str | None = None,
    files: Iterable[SourceFile] | None = None,
    force: bool = False,
    retries: int = 4,
    backoff: float = 0.5,
    timeout: float = 30.0,
    workers: int = 8,
    progress: bool = True,
) -> DownloadReport:
    """Fetch every pinned file not already present and verified in ``dest`` (default: the cache).

    Files fail independently; after all were tried, one error lists the ones that failed (the others
    stay downloaded, so a rerun only fetches what is missing).
    """
    dest = Path(dest) if dest is not None else upstream_dir()
    base = base_url(base_url_override)
    report = DownloadReport(dest=dest, base_url=base)
    todo: list[SourceFile] = []
    with _dir_lock(dest):
        for f in files if files is not None else source_files():
            verified = is_verified(dest, f)
            if verified and not force:
                report.skipped.append(f.path)
                continue
            if (
                not verified
            ):  # wrong bytes under the real name must not survive; good ones stay until replaced
                (dest / f.path).unlink(missing_ok=True)
            todo.append(f)
        if todo:
            _run(todo, dest, base, report, retries, backoff, timeout, workers, progress)
    return report


def _run(
    todo: list[SourceFile],
    dest: Path,
    base: str,
    report: DownloadReport,
    retries: int,
    backoff: float,
    timeout: float,
    workers: int,
    progress: bool,
) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    lock = threading.Lock()
    errors: dict[str, Exception] = {}
    fetched = [0]  # bytes so far; sizes are not pinned (only hashes), so bytes are a count, not a bar
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("files"),
        TimeElapsedColumn(),
        disable=not progress,
    ) as bar:
        files_task = bar.add_task("downloading", total=len(todo))

        def on_bytes(n: int) -> None:
            with lock:
                fetched[0] += n
                mb = fetched[0] / 1e6
            bar.update(files_task, description=f"downloading ({mb:.1f} MB)")

        # After a file exhausts its retries on network errors, the others would too (no network, server
        # down): stop instead of making the user wait through every file's retries.
        abort = threading.Event()
        cancel = threading.Event()  # Ctrl-C: in-flight files stop at their next chunk, .part files stay
        skipped: list[str] = []

        def one(f: SourceFile) -> None:
            if abort.is_set() or cancel.is_set():
                with lock:
                    skipped.append(f.path)
                bar.advance(files_task)
                return
            try:
                fetch_file(
                    f,
                    dest,
                    base,
                    retries=retries,
                    backoff=backoff,
                    timeout=timeout,
                    on_bytes=on_bytes,
                    report=report,
                    cancel=cancel,
                )
            except _Cancelled:
                pass
            except (DownloadError, DataIntegrityError) as e:
                with lock:
                    errors[f.path] = e
                if isinstance(e, NetworkError):
                    abort.set()
            finally:
                bar.advance(files_task)

        with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
            try:
                list(pool.map(one, todo))
            except KeyboardInterrupt:
                cancel.set()
                print(
                    "\ninterrupted: partial files are kept and resumed by the next `votabench data download`",
                    file=sys.stderr,
                )
                raise
    if errors:
        ordered = [errors[f.path] for f in todo if f.path in errors]
        first = ordered[0]
        more = f"; {len(ordered) - 1} more files failed" if len(ordered) > 1 else ""
        if skipped:
            more += f"; {len(skipped)} files not attempted after that network failure"
        if len(ordered) > 1 or skipped:
            more += " (rerun `votabench data download` to fetch what is missing)"
        # Keep the error type of the first failure: a hash mismatch stays a DataIntegrityError.
        raise type(first)(f"{first}{more}")


def partial_files(dest: Path | None = None) -> list[Path]:
    """Leftover ``.part`` files of an interrupted download (resumed by the next download)."""
    dest = Path(dest) if dest is not None else upstream_dir()
    if not dest.is_dir():
        return []
    return sorted(dest.rglob(f"*{PART_SUFFIX}"))
