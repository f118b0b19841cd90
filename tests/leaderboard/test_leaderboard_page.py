"""The generated table and page: current, escaped, self-contained; rendered and sorted in Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html import unescape as html_unescape
from html.parser import HTMLParser
from pathlib import Path

import pytest
from lb_helpers import LEADERBOARD, REPO, SUBMISSIONS, reported_dict

from votabench.leaderboard.build import build, load_entries, render_html, render_markdown
from votabench.leaderboard.submission import load_submission
from votabench.scoring.metrics import table_columns

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
HOSTILE = '<script>document.title="pwned"</script> & "quoted"'


def test_committed_readme_and_page_are_current() -> None:
    entries = load_entries(LEADERBOARD / "submissions")
    assert (LEADERBOARD / "README.md").read_text() == render_markdown(entries), (
        "run `votabench leaderboard build`"
    )
    assert (LEADERBOARD / "index.html").read_text() == render_html(entries), (
        "run `votabench leaderboard build`"
    )


def test_readme_has_the_papers_layout_for_both_splits() -> None:
    md = (LEADERBOARD / "README.md").read_text()
    header = "| Method | " + " | ".join(table_columns()) + " |"
    assert md.count(header) == 2
    assert "## Seen (549 episodes)" in md and "## Unseen (646 episodes)" in md
    assert "| Qwen2-VL (7B) + D²PO [1] | 84.72 | 66.67 |" in md
    assert "arxiv.org/abs/2503.10480" in md


def test_page_has_no_external_assets() -> None:
    page = (LEADERBOARD / "index.html").read_text()
    assert "<link" not in page and " src=" not in page and "@import" not in page and "url(" not in page
    assert "default-src 'none'" in page  # the CSP forbids loading anything, should a future edit try


def test_best_cells_are_shaded_among_non_baseline_rows_only() -> None:
    page = (LEADERBOARD / "index.html").read_text()
    rows = re.findall(r'<tr class="(\w+)" data-name="([^"]+)">(.*?)</tr>', page)
    baselines = {s.name for s in (load_submission(p) for p in SUBMISSIONS) if s.baseline}
    assert baselines
    shaded = {name for _, name, cells in rows if 'best"' in cells}
    assert shaded and not shaded & baselines
    assert "paper-qwen2-vl-7b-d2po" in shaded  # best seen overall SR among the planners


def _site(tmp_path: Path) -> Path:
    """The committed submissions plus a row whose label is hostile markup, built into tmp_path."""
    site = tmp_path / "leaderboard"
    (site / "submissions").mkdir(parents=True)
    for p in SUBMISSIONS:
        shutil.copy(p, site / "submissions" / p.name)
    row = reported_dict("seen", 100.0)
    row.update(name="zz-hostile", label=HOSTILE)
    (site / "submissions" / "zz-hostile.json").write_text(json.dumps(row))
    build(site)
    return site


class _Rows(HTMLParser):
    """(name, {column: data-v}) per body row of each table, in DOM order; and each header's aria-sort."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[tuple[str, dict[str, str]]]] = {}
        self.sorted: dict[str, str] = {}
        self._table = ""
        self._in_body = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "table":
            self._table = str(a.get("id", "")).removeprefix("table-")
            self.tables[self._table] = []
        elif tag == "tbody":
            self._in_body = True
        elif tag == "tr" and self._in_body:
            self.tables[self._table].append((str(a["data-name"]), {}))
        elif tag == "td" and self._in_body and "data-col" in a:
            self.tables[self._table][-1][1][str(a["data-col"])] = str(a["data-v"])
        elif tag == "th" and a.get("aria-sort"):
            self.sorted[self._table] = f"{a['data-col']}:{a['aria-sort']}"

    def handle_endtag(self, tag: str) -> None:
        if tag == "tbody":
            self._in_body = False


def _chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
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
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
        *args,
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=90, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    return res


def _dom(tmp_path: Path, page: Path, fragment: str = "") -> _Rows:
    res = _chromium(tmp_path, "--dump-dom", page.as_uri() + fragment)
    parser = _Rows()
    parser.feed(res.stdout)
    parser.title = res.stdout.split("<title>", 1)[1].split("</title>", 1)[0]  # type: ignore[attr-defined]
    return parser


needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install -y chromium)"
)


@pytest.mark.browser
@needs_chromium
def test_page_renders_rows_and_sorts_in_chromium(tmp_path: Path) -> None:
    site = _site(tmp_path)
    page = site / "index.html"
    subs = [json.loads(p.read_text()) for p in sorted((site / "submissions").glob("*.json"))]
    want = {split: {s["name"] for s in subs if split in s["splits"]} for split in ("seen", "unseen")}

    dom = _dom(tmp_path, page)
    assert dom.title == "VoTa-Bench leaderboard"  # the hostile label's script did not run
    for split in ("seen", "unseen"):
        rows = dom.tables[split]
        assert {name for name, _ in rows} == want[split]
        sr = [float(c["overall-sr"]) for _, c in rows]
        assert sr == sorted(sr, reverse=True)  # ranked by overall SR
    hostile = dict(dom.tables["seen"])["zz-hostile"]
    assert hostile["method"] == HOSTILE  # shown as text, not parsed as markup

    # Clicks replayed through the page's own click handlers: 1st click sorts descending, 2nd ascending.
    dom = _dom(tmp_path, page, "#click=seen-overall-sr,seen-overall-sr")
    sr = [float(c["overall-sr"]) for _, c in dom.tables["seen"]]
    assert sr == sorted(sr) and sr[0] < sr[-1]
    assert dom.sorted == {"seen": "overall-sr:ascending"}

    dom = _dom(tmp_path, page, "#click=unseen-heat-place-pl")
    pl = [float(c["heat-place-pl"]) for _, c in dom.tables["unseen"]]
    assert pl == sorted(pl, reverse=True) and dom.sorted == {"unseen": "heat-place-pl:descending"}
    # Stable: ties keep the overall-SR order.
    ties = [c for c in dom.tables["unseen"] if float(c[1]["heat-place-pl"]) == 0.0]
    assert [float(c["overall-sr"]) for _, c in ties] == sorted(
        (float(c["overall-sr"]) for _, c in ties), reverse=True
    )

    dom = _dom(tmp_path, page, "#click=seen-method")
    names = [c["method"].lower() for _, c in dom.tables["seen"]]
    assert names == sorted(names)


# Measures the page as laid out, then scrolls every table frame to its right end and measures again;
# the numbers land in <pre id="measure"> for --dump-dom. Injected into a copy of the page only.
_MEASURE_JS = """<script>
(function(){
  var out = {viewport: window.innerWidth, page: document.documentElement.scrollWidth, frames: []};
  document.querySelectorAll('.wrap').forEach(function(w){
    var t = w.querySelector('table'), heads = t.tHead.rows[1].cells, last = heads[heads.length - 1];
    var name = t.tBodies[0].rows[0].querySelector('td.name'), rank = t.tBodies[0].rows[0].cells[0];
    var f = {overflowX: getComputedStyle(w).overflowX, client: w.clientWidth, scroll: w.scrollWidth,
             frameLeft: w.getBoundingClientRect().left, frameRight: w.getBoundingClientRect().right,
             lastRight: last.getBoundingClientRect().right, nameLeft: name.getBoundingClientRect().left,
             rankLeft: rank.getBoundingClientRect().left};
    w.scrollLeft = w.scrollWidth;
    window.scrollTo(0, window.scrollY + name.getBoundingClientRect().top - 200);  // hit tests: in view
    var r = name.getBoundingClientRect(), hit = document.elementFromPoint(r.left + 4, r.top + r.height / 2);
    f.scrolledBy = w.scrollLeft;
    f.scrolledLastRight = last.getBoundingClientRect().right;
    f.scrolledNameLeft = r.left;
    f.scrolledRankLeft = rank.getBoundingClientRect().left;
    f.nameOnTop = !!hit && name.contains(hit);
    out.frames.push(f);
  });
  window.scrollTo(0, 0);
  var pre = document.createElement('pre'); pre.id = 'measure'; pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
})();
</script></body>"""

WIDTHS = (800, 1400, 1920)


@pytest.mark.browser
@needs_chromium
@pytest.mark.parametrize("width", WIDTHS)
def test_page_fits_or_scrolls_in_its_frame_with_the_method_column_in_view(tmp_path: Path, width: int) -> None:
    """Screenshots at three widths (artifacts/leaderboard/index-<width>.png, git-ignored, for a person to
    look at); nothing is clipped: a table fits its frame or scrolls inside it, and the rank and method
    columns stay visible and on top after scrolling to the right end."""
    page = tmp_path / "measure.html"
    page.write_text((LEADERBOARD / "index.html").read_text().replace("</body>", _MEASURE_JS, 1))
    res = _chromium(tmp_path, f"--window-size={width},1000", "--dump-dom", page.as_uri())
    m = json.loads(html_unescape(res.stdout.split('<pre id="measure">', 1)[1].split("</pre>", 1)[0]))
    assert m["viewport"] == width
    assert m["page"] <= width, "the page itself scrolls sideways: a table overflows its frame"
    assert len(m["frames"]) == 4  # seen and unseen, each with its table of goal conditions
    for f in m["frames"]:
        fits = f["scroll"] <= f["client"]
        if width >= 1400:
            assert fits, f"at {width} px the table needs {f['scroll']} px but its frame has {f['client']}"
        if fits:
            assert f["lastRight"] <= f["frameRight"] + 0.5 and f["scrolledBy"] == 0
            continue
        assert f["overflowX"] in ("auto", "scroll")
        assert f["lastRight"] > f["frameRight"]  # before scrolling, Overall PL is out of view ...
        assert f["scrolledBy"] > 0 and f["scrolledLastRight"] <= f["frameRight"] + 0.5  # ... and reachable
        # The rank and method columns did not move with the scroll and nothing is drawn over them.
        assert abs(f["scrolledRankLeft"] - f["rankLeft"]) < 0.5 and f["rankLeft"] >= f["frameLeft"] - 0.5
        assert abs(f["scrolledNameLeft"] - f["nameLeft"]) < 0.5 and f["nameOnTop"]

    shot = REPO / "artifacts" / "leaderboard" / f"index-{width}.png"
    shot.parent.mkdir(parents=True, exist_ok=True)
    shot.unlink(missing_ok=True)
    # The screenshot shows the scrolled state (the injected script scrolls), so at 800 px the sticky
    # columns can be seen beside the Overall column.
    _chromium(tmp_path, f"--window-size={width},1000", f"--screenshot={shot}", page.as_uri())
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 30_000
