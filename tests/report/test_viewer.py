"""`votabench view`: the page of real runs (the expert's, a hostile policy's, an image run's) holds what a
person needs to read an episode, escapes every string, needs no network, and is served on loopback
only; in Chromium it loads without a console message, filters, sorts and opens episodes."""

from __future__ import annotations

import base64
import hashlib
import io
import json
import re
import shutil
import subprocess
import sys
import urllib.error
import urllib.request
from html import unescape
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest
from PIL import Image
from typer.testing import CliRunner
from viewpolicies import HOSTILE_META, HOSTILE_RAW, HOSTILE_STEP, PWNED, Hostile

from votabench.cli.main import app
from votabench.report.viewer import IMAGE_PREFIX, ViewError, build_page, make_server, serve_in_thread
from votabench.runner import RunConfig, Runner
from votabench.runs.rundir import read_run

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install -y chromium)"
)
# A run folder's name is shown on the page too: it is untrusted as well.
HOSTILE_DIR = 'hostile <b onmouseover="x">&amp; run'


def _run(out: Path, policy: str = "expert", limit: int = 30, **kw: Any) -> Path:
    instance = Hostile() if policy == "hostile" else None
    cfg = RunConfig(policy=policy, split="seen", limit=limit, lanes=8, **kw)
    Runner(cfg, out, progress=False, **({"policy": instance} if instance else {})).run()
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("view-runs")
    return {
        "expert": _run(base / "expert"),
        "random": _run(base / "random", "random", limit=40),
        "hostile": _run(base / HOSTILE_DIR, "hostile", limit=4),
    }


def _blocks(page: str) -> dict[str, Any]:
    """The page's JSON blocks by element id, decoded."""
    found = re.findall(r'<script type="application/json" id="([\w-]+)">(.*?)</script>', page, re.S)
    return {k: json.loads(v) for k, v in found}


class _Tags(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


# ---------------------------------------------------------------------------------------- the page
def test_every_string_is_escaped_and_kept_exactly(runs: dict[str, Path]) -> None:
    page = build_page([runs["hostile"]]).html
    # Only the page's own elements: no tag, attribute or handler from an answer, a step or a folder name.
    parser = _Tags()
    parser.feed(page)
    tags = [t for t, _ in parser.tags]
    n_episodes = len(read_run(runs["hostile"]).records)
    assert sorted(set(tags)) == ["body", "head", "html", "meta", "noscript", "p", "script", "style", "title"]
    scripts = [a for t, a in parser.tags if t == "script"]
    assert len(scripts) == 2 + n_episodes  # the index, the program, one block per episode
    assert sum(a == {} for a in scripts) == 1  # one executable script: the page's own
    assert all(a.get("type") in (None, "application/json") for a in scripts)
    assert not any(k.startswith("on") for _, a in parser.tags for k in a)
    # The data is faithful: every hostile string comes back exactly from the JSON blocks.
    blocks = _blocks(page)
    assert [r["name"] for r in blocks["vb-index"]["runs"]] == [HOSTILE_DIR]
    for k in range(n_episodes):
        steps = blocks[f"ep-{k}"]["runs"][0]["steps"]
        obj = steps[0]["step"].removeprefix("find ")
        assert steps[0]["raw"] == HOSTILE_RAW.replace("{obj}", obj)
        assert all(steps[0]["meta"][key] == value for key, value in HOSTILE_META.items())
        assert steps[1]["step"] == HOSTILE_STEP and steps[1]["kind"] == "invalid"
    # The title is escaped HTML (the folder name), the JSON has no character that could end its element.
    title = page.split("<title>", 1)[1].split("</title>", 1)[0]
    assert unescape(title) == f"votabench view: {HOSTILE_DIR}" and "<" not in title
    for body in re.findall(r'<script type="application/json"[^>]*>(.*?)</script>', page, re.S):
        assert "<" not in body and ">" not in body and "&" not in body


def test_the_script_and_style_run_by_hash_and_nothing_else_loads(runs: dict[str, Path]) -> None:
    page = build_page([runs["expert"]]).html
    csp = page.split('http-equiv="Content-Security-Policy" content="', 1)[1].split('"', 1)[0]
    directives = dict(d.strip().split(" ", 1) for d in csp.split(";") if d.strip())
    assert directives["default-src"] == "'none'" and directives["img-src"] == "data:"
    assert "unsafe-inline" not in csp and "http" not in csp
    script = page.split("<script>", 1)[1].split("</script>", 1)[0]
    style = page.split("<style>", 1)[1].split("</style>", 1)[0]

    def digest(text: str) -> str:
        return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode()).digest()).decode() + "'"

    assert directives["script-src"] == digest(script) and directives["style-src"] == digest(style)
    outside_data = re.sub(r'<script type="application/json".*?</script>', "", page, flags=re.S)
    for needle in ("http://", "https://", "<link", "@import", "url(", "fetch(", "XMLHttpRequest"):
        assert needle not in outside_data


def test_episode_details_hold_goal_observations_answers_and_end_conditions(runs: dict[str, Path]) -> None:
    page = build_page([runs["expert"], runs["random"]])
    blocks = _blocks(page.html)
    index = blocks["vb-index"]
    expert, random = (read_run(runs[n]) for n in ("expert", "random"))
    assert page.n_episodes == len(index["rows"]) == 40 and page.n_replayed == 70
    # These records carry the session's goal-condition counts: GC comes from them (the re-executed
    # final state's conditions are still listed, and agree).
    assert index["gc"] is True
    # Rows: the union, in the runs' selection order; an episode of one run only has no cell of the other.
    assert expert.manifest and random.manifest
    assert [r["id"] for r in index["rows"]] == random.manifest.episode_ids[:40]
    assert [r["id"] for r in index["rows"][:30]] == expert.manifest.episode_ids
    assert all(r["r"][0] is None for r in index["rows"][30:])
    for k, row in enumerate(index["rows"][:30]):
        d = blocks[f"ep-{k}"]
        a = d["runs"][0]
        assert row["r"][0]["ok"] is True and a["ok"] is True and d["goal"] and d["goal"] == row["g"]
        first = a["steps"][0]
        assert first["obs"] == "You are at the starting position. Nothing is held."
        assert all("obs" in s or s.get("same") for s in a["steps"]) and not any(
            s.get("differs") for s in a["steps"]
        )
        assert a["conds"] and all(ok for _, ok in a["conds"])  # the expert meets every condition
        assert row["r"][0]["gc"] == a["gc"] == 1.0 and "gc_replayed" not in a
        assert "raw" not in first and a["answers"] is False  # the expert gives steps, not answers
    failed = [k for k, r in enumerate(index["rows"]) if r["r"][1] and not r["r"][1]["ok"]]
    assert failed
    for k in failed:
        b = blocks[f"ep-{k}"]["runs"][1]
        assert b["conds"] and not all(ok for _, ok in b["conds"])
        assert {c for c, ok in b["conds"] if not ok} == set(b["fail"])  # re-executed = recorded
        assert index["rows"][k]["r"][1]["cat"]  # a failed episode has a failure category
        met = sum(ok for _, ok in b["conds"])
        assert index["rows"][k]["r"][1]["gc"] == b["gc"] == round(met / len(b["conds"]), 4) < 1
    assert len(random.records) == 40
    # The runs' GC: the mean of their episodes' (the expert 100, the random policy below it).
    assert index["runs"][0]["gc"] == 100.0 and index["runs"][1]["gc"] < 100


def test_goal_condition_column_only_when_the_records_have_it(runs: dict[str, Path], tmp_path: Path) -> None:
    run = tmp_path / "with-gc"
    shutil.copytree(runs["random"], run)
    lines = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines()]
    for rec in lines:
        del rec["goal_conditions_met"], rec["goal_conditions_total"]  # as an older votabench wrote them
        rec["goal_conditions"] = [
            {"condition": "a", "satisfied": True},
            {"condition": "b", "satisfied": False},
        ]
    (run / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    index = _blocks(build_page([run], observations=False).html)["vb-index"]
    assert index["gc"] is True and {r["r"][0]["gc"] for r in index["rows"]} == {0.5}
    detail = _blocks(build_page([run], observations=False).html)["ep-0"]["runs"][0]
    assert detail["rconds"] == [["a", True], ["b", False]] and "conds" not in detail


def test_goal_condition_counts_of_the_records_come_first(runs: dict[str, Path], tmp_path: Path) -> None:
    run = tmp_path / "with-counts"
    shutil.copytree(runs["random"], run)
    lines = [json.loads(x) for x in (run / "episodes.jsonl").read_text().splitlines()]
    for rec in lines:
        rec["goal_conditions_met"], rec["goal_conditions_total"] = 1, 4
    (run / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    page = build_page([run])
    blocks = _blocks(page.html)
    assert {r["r"][0]["gc"] for r in blocks["vb-index"]["rows"]} == {0.25}
    assert blocks["vb-index"]["runs"][0]["gc"] == 25.0
    part = blocks["ep-0"]["runs"][0]
    assert part["gc"] == 0.25 and "gc_replayed" not in part and part["conds"]  # the conditions still shown
    # Without records' counts (an older votabench's) or re-execution there is no GC to show: no column.
    old = tmp_path / "without-counts"
    shutil.copytree(runs["random"], old)
    lines = [json.loads(x) for x in (old / "episodes.jsonl").read_text().splitlines()]
    for rec in lines:
        del rec["goal_conditions_met"], rec["goal_conditions_total"]
    (old / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    plain = _blocks(build_page([old], observations=False).html)["vb-index"]
    assert plain["gc"] is False and not any("gc" in r["r"][0] for r in plain["rows"])
    assert "gc" not in plain["runs"][0]
    # With re-execution, such records get GC from the re-executed final state, marked so.
    replayed = _blocks(build_page([old]).html)
    assert replayed["vb-index"]["gc"] is True and replayed["ep-0"]["runs"][0]["gc_replayed"] is True


def test_image_runs_embed_the_frames_the_model_saw(tmp_path: Path) -> None:
    run = _run(tmp_path / "img", limit=2, observation="image")
    page = build_page([run])
    steps = _blocks(page.html)["ep-0"]["runs"][0]["steps"]
    assert page.n_images == sum(
        len(d["runs"][0]["steps"]) + 1 for d in [_blocks(page.html)[f"ep-{k}"] for k in range(2)]
    )
    assert all(s["img"].startswith(IMAGE_PREFIX) and "obs" not in s for s in steps)
    frame = Image.open(io.BytesIO(base64.b64decode(steps[0]["img"].removeprefix(IMAGE_PREFIX))))
    assert frame.format == "PNG" and frame.size == (448, 448)


def test_runs_of_another_backend_show_their_records_and_say_why_not_more(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    run = tmp_path / "thor"
    shutil.copytree(runs["expert"], run)
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["config"]["backend"] = "ai2thor"
    (run / "manifest.json").write_text(json.dumps(manifest))
    page = build_page([run])
    blocks = _blocks(page.html)
    assert page.n_replayed == 0 and "ai2thor backend" in blocks["vb-index"]["runs"][0]["notes"][0]
    assert "obs" not in blocks["ep-0"]["runs"][0]["steps"][0] and blocks["ep-0"]["goal"]


def test_bad_inputs_are_one_line_errors(runs: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(ViewError, match="at most 2"):
        build_page([runs["expert"]] * 3)
    with pytest.raises(ViewError, match="not a directory"):
        build_page([tmp_path / "missing"])
    cli = CliRunner()
    res = cli.invoke(app, ["view", str(runs["expert"]), str(runs["random"])])
    assert res.exit_code == 2 and "--out" in res.output
    res = cli.invoke(app, ["view", str(runs["expert"]), "--serve", "--out", str(tmp_path / "x.html")])
    assert res.exit_code == 2 and "not both" in res.output


def test_cli_writes_the_page_beside_the_run(runs: dict[str, Path], tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(runs["expert"], run)
    res = CliRunner().invoke(app, ["view", str(run)])
    assert res.exit_code == 0, res.output
    assert f"wrote {run / 'view.html'} (30 episodes of 1 run" in res.output
    assert _blocks((run / "view.html").read_text())["vb-index"]["rows"][0]["id"]


# ------------------------------------------------------------------------------------------ serving
def test_served_on_loopback_only(runs: dict[str, Path]) -> None:
    page = build_page([runs["expert"]], observations=False)
    server, thread = serve_in_thread(page)
    try:
        host, port = server.server_address[:2]
        assert host == "127.0.0.1"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.read().decode() == page.html
            assert "default-src 'none'" in r.headers["Content-Security-Policy"]
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(f"http://127.0.0.1:{port}/manifest.json", timeout=10)
        assert e.value.code == 404
    finally:
        server.shutdown()
        server.server_close()
        thread.join(10)
    with pytest.raises(ViewError, match="cannot serve"):
        busy = make_server(page)
        try:
            make_server(page, busy.server_address[1])
        finally:
            busy.server_close()


def test_cli_serves_until_stopped(runs: dict[str, Path]) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "votabench",
            "view",
            str(runs["expert"]),
            "--serve",
            "--port",
            "0",
            "--no-observations",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        url = re.search(r"http://127\.0\.0\.1:\d+/", line)
        assert url, (line, proc.stderr.read() if proc.poll() is not None and proc.stderr else "")
        with urllib.request.urlopen(url.group(0), timeout=10) as r:
            assert _blocks(r.read().decode())["vb-index"]["rows"]
    finally:
        proc.terminate()
        proc.wait(30)


# -------------------------------------------------------------------------------------- in Chromium
def _chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """Headless Chromium (the leaderboard page test's flags), with the console logged to stderr."""
    assert CHROMIUM is not None
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--hide-scrollbars",
        "--enable-logging=stderr",
        "--v=0",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
        *args,
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    return res


def _console(res: subprocess.CompletedProcess[str]) -> list[str]:
    """What the page wrote to the console: errors, CSP violations, uncaught exceptions, logs."""
    return [ln for ln in res.stderr.splitlines() if ":CONSOLE" in ln]


class _Dom(HTMLParser):
    """The ids of the table's rows, the detail's raw answers and step headers, the title."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[str] = []
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self._raw: list[str] | None = None
        self.raws: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "tr" and a.get("data-id"):
            self.rows.append(str(a["data-id"]))
        if tag == "pre" and a.get("class") == "raw":
            self._raw = []
        elif tag == "span" and self._raw is not None and a.get("class") == "ctl":
            self._raw.append("<ctl>")

    def handle_data(self, data: str) -> None:
        if self._raw is not None:
            self._raw.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "pre" and self._raw is not None:
            self.raws.append("".join(self._raw))
            self._raw = None


def _dom(tmp_path: Path, page: Path, fragment: str = "", width: int = 1400) -> tuple[_Dom, str]:
    res = _chromium(tmp_path, f"--window-size={width},1000", "--dump-dom", page.as_uri() + fragment)
    assert _console(res) == []
    dom = _Dom()
    dom.feed(res.stdout)
    return dom, res.stdout


@pytest.mark.browser
@needs_chromium
def test_page_loads_without_console_messages_and_filters_by_its_link(
    runs: dict[str, Path], tmp_path: Path
) -> None:
    page = tmp_path / "view.html"
    page.write_text(build_page([runs["expert"], runs["random"]]).html)
    index = _blocks(page.read_text())["vb-index"]
    dom, html = _dom(tmp_path, page)
    assert dom.rows == [r["id"] for r in index["rows"]] and 'data-ready-ms="' in html
    heat = [r["id"] for r in index["rows"] if r["t"] == "Heat & Place"]
    dom, _ = _dom(tmp_path, page, "#type=Heat%20%26%20Place")
    assert dom.rows == heat and 0 < len(heat) < len(index["rows"])
    # Random failed, the expert succeeded: "differ" keeps the episodes both ran.
    both = [r["id"] for r in index["rows"] if r["r"][0] and r["r"][1]]
    dom, _ = _dom(tmp_path, page, "#diff=1&ok1=0")
    assert dom.rows == both
    dom, _ = _dom(tmp_path, page, "#q=no-such-episode")
    assert dom.rows == []
    # Sorted by the random run's steps, descending; a missing cell sorts last.
    dom, _ = _dom(tmp_path, page, "#sort=n1:desc")
    steps = {r["id"]: r["r"][1]["n"] if r["r"][1] else -1 for r in index["rows"]}
    assert [steps[i] for i in dom.rows] == sorted(steps.values(), reverse=True)


@pytest.mark.browser
@needs_chromium
def test_an_image_run_shows_its_frames_without_console_messages(tmp_path: Path) -> None:
    run = _run(tmp_path / "img", limit=2, observation="image")
    page = tmp_path / "view.html"
    page.write_text(build_page([run]).html)
    blocks = _blocks(page.read_text())
    first = blocks["vb-index"]["rows"][0]["id"]
    for width in (800, 1400):  # _dom asserts that the console stayed empty (a blocked image would log)
        dom, _ = _dom(tmp_path, page, "#ep=" + first.replace("#", "%23"), width)
        images = [a for t, a in dom.tags if t == "img"]
        # One frame before each output, and the one after the last.
        assert len(images) == len(blocks["ep-0"]["runs"][0]["steps"]) + 1
        assert all(str(a["src"]).startswith(IMAGE_PREFIX) for a in images)


@pytest.mark.browser
@needs_chromium
def test_hostile_answers_show_as_text_and_run_nothing(runs: dict[str, Path], tmp_path: Path) -> None:
    page = tmp_path / "view.html"
    page.write_text(build_page([runs["hostile"]]).html)
    index = _blocks(page.read_text())["vb-index"]
    first = index["rows"][0]["id"]
    dom, html = _dom(tmp_path, page, "#ep=" + first.replace("#", "%23"))
    title = html.split("<title>", 1)[1].split("</title>", 1)[0]
    assert PWNED not in unescape(title) and unescape(title).endswith(HOSTILE_DIR)
    assert not any(t == "img" for t, _ in dom.tags)  # no image: the answer's <img> is text
    assert not any(k.startswith("on") for _, a in dom.tags for k in a)
    obj = _blocks(page.read_text())["ep-0"]["runs"][0]["steps"][0]["step"].removeprefix("find ")
    shown = HOSTILE_RAW.replace("{obj}", obj)
    for ch in "\u202e\u202c\u2066\u2069\u200b\u200f":  # each invisible or bidi character is a visible mark
        shown = shown.replace(ch, f"<ctl>U+{ord(ch):04X}")
    assert dom.raws[0] == shown


# Drives the page as a person would (typing, choosing, clicking) and writes what it saw into
# <pre id="probe">. Injected into a copy of the page, with its hash added to the page's policy.
_PROBE = """(function () {
  function rows() { return Array.prototype.map.call(document.querySelectorAll("tbody tr[data-id]"),
    function (tr) { return tr.getAttribute("data-id"); }); }
  function set(el, v, ev) { el.value = v; el.dispatchEvent(new Event(ev)); }
  var out = {all: rows()};
  var q = document.querySelector("input.search"), type = document.querySelector('select[name="type"]');
  var ok = document.querySelector('select[name="ok0"]');
  set(q, "QUERY", "input"); out.search = rows(); set(q, "", "input");
  set(type, "Heat & Place", "change"); out.type = rows();
  set(ok, "0", "change"); out.typeFailed = rows(); out.hash = location.hash;
  set(type, "", "change"); set(ok, "", "change");
  document.querySelector('th[data-col="n0"] button').click();
  out.byStepsDesc = rows();
  document.querySelector('th[data-col="n0"] button').click();
  out.byStepsAsc = rows();
  document.querySelector('tr[data-id="OPEN"]').click();
  out.opened = document.querySelector(".detail h2").textContent;
  out.stepCards = document.querySelectorAll(".detail .step:not(.none)").length;
  out.goal = document.querySelector(".detail .goal").textContent;
  var pre = document.createElement("pre"); pre.id = "probe"; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
})();"""


@pytest.mark.browser
@needs_chromium
def test_typing_choosing_sorting_and_opening_in_chromium(runs: dict[str, Path], tmp_path: Path) -> None:
    html = build_page([runs["random"]]).html
    index = _blocks(html)["vb-index"]
    rows = index["rows"]
    query = rows[3]["id"][:-2]  # a trial id: its annotations share it
    opened = rows[5]
    probe = _PROBE.replace("QUERY", query).replace("OPEN", opened["id"])
    digest = "'sha256-" + base64.b64encode(hashlib.sha256(probe.encode()).digest()).decode() + "'"
    html = html.replace("script-src ", f"script-src {digest} ", 1).replace(
        "</body>", f"<script>{probe}</script></body>"
    )
    page = tmp_path / "probe.html"
    page.write_text(html)
    res = _chromium(tmp_path, "--dump-dom", page.as_uri())
    assert _console(res) == []
    out = json.loads(unescape(res.stdout.split('<pre id="probe">', 1)[1].split("</pre>", 1)[0]))
    ids = [r["id"] for r in rows]
    assert out["all"] == ids
    assert out["search"] == [i for i in ids if query in i] and len(out["search"]) >= 1
    assert out["type"] == [r["id"] for r in rows if r["t"] == "Heat & Place"]
    assert out["typeFailed"] == out["type"]  # random fails every one
    assert "type=Heat%20%26%20Place" in out["hash"] and "ok0=0" in out["hash"]
    n = {r["id"]: r["r"][0]["n"] for r in rows}
    # Stable sorts: ties keep the run's order.
    assert out["byStepsDesc"] == sorted(ids, key=lambda i: -n[i])
    assert out["byStepsAsc"] == sorted(ids, key=lambda i: n[i])
    assert out["opened"] == opened["id"] and out["goal"] == opened["g"]
    assert out["stepCards"] == opened["r"][0]["n"]
