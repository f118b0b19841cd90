"""Size and speed of `votabench view` pages, in headless Chromium (docs/viewer.md records the numbers).

For each page (one run directory; two joined by ``+``: side by side; two joined by ``,``: merged into
one directory first, e.g. both splits of a policy as one 1,195-episode run) it builds the page (wall
and CPU time), writes it, and loads it ``--repeat`` times in Chromium: the load time is the page's own
``data-ready-ms`` mark (from the start of navigation until the whole document is parsed and the table
is drawn). A probe injected into a copy of the page (its hash added to the page's policy) then times
opening the episode with the most steps and filtering the table by a task type. Prints a markdown table.

    votabench eval --policy expert --split seen --out runs/expert-seen
    votabench eval --policy random --split seen --out runs/random-seen
    votabench eval --policy expert --split unseen --out runs/expert-unseen
    votabench eval --policy expert --split seen --observation image --out runs/expert-seen-image
    python benchmarks/bench_view.py runs/expert-seen runs/random-seen runs/expert-seen+runs/random-seen \
        runs/expert-seen,runs/expert-unseen runs/expert-seen-image
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import re
import shutil
import statistics
import subprocess
import tempfile
import time
from html import unescape
from pathlib import Path

from votabench.report.viewer import build_page

PROBE = """(function () {
  var rows = document.querySelectorAll("tbody tr[data-id]"), t0 = performance.now();
  document.querySelector('tr[data-id="OPEN"]').click();
  void document.querySelector(".detail").offsetHeight;  // style and layout included
  var open = performance.now() - t0, t1 = performance.now();
  var type = document.querySelector('select[name="type"]');
  type.value = type.options[1].value; type.dispatchEvent(new Event("change"));
  void document.querySelector(".list").offsetHeight;
  var filter = performance.now() - t1;
  var pre = document.createElement("pre"); pre.id = "probe";
  pre.textContent = JSON.stringify({open: open, filter: filter, rows: rows.length,
    cards: document.querySelectorAll(".detail .step").length});
  document.body.appendChild(pre);
})();"""


def chromium(page: Path, profile: Path) -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise SystemExit("needs Debian's chromium (apt-get install -y chromium)")
    cmd = [
        exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--no-first-run",
        f"--user-data-dir={profile}", "--window-size=1400,1000", "--dump-dom", page.as_uri(),
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=True)
    return res.stdout


def merged(dirs: list[Path], work: Path) -> Path:
    """One run directory holding the records and the selections of ``dirs`` (say, both splits)."""
    out = work / "+".join(d.name for d in dirs)
    out.mkdir()
    manifest = json.loads((dirs[0] / "manifest.json").read_text())
    selections = [json.loads((d / "manifest.json").read_text())["episode_ids"] for d in dirs]
    manifest["episode_ids"] = [i for ids in selections for i in ids]
    manifest.pop("episodes_sha256", None)
    (out / "manifest.json").write_text(json.dumps(manifest))
    (out / "episodes.jsonl").write_text("".join((d / "episodes.jsonl").read_text() for d in dirs))
    return out


def measure(spec: str, repeat: int, work: Path) -> dict[str, object]:
    dirs = [merged([Path(q) for q in p.split(",")], work) if "," in p else Path(p) for p in spec.split("+")]
    t0, c0 = time.perf_counter(), time.process_time()
    page = build_page(dirs)
    build_s, build_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    out = work / "page.html"
    out.write_text(page.html)
    loads = []
    for _ in range(repeat):
        dom = chromium(out, work / "profile")
        loads.append(int(re.search(r'data-ready-ms="(\d+)"', dom).group(1)))  # type: ignore[union-attr]
    index = json.loads(
        re.search(r'<script type="application/json" id="vb-index">(.*?)</script>', page.html, re.S).group(1)  # type: ignore[union-attr]
    )
    longest = max(index["rows"], key=lambda r: max((c or {}).get("n", 0) for c in r["r"]))
    probe = PROBE.replace("OPEN", longest["id"])
    digest = "'sha256-" + base64.b64encode(hashlib.sha256(probe.encode()).digest()).decode() + "'"
    probed = page.html.replace("script-src ", f"script-src {digest} ", 1)
    (work / "probe.html").write_text(probed.replace("</body>", f"<script>{probe}</script></body>"))
    dom = chromium(work / "probe.html", work / "profile")
    got = json.loads(unescape(dom.split('<pre id="probe">', 1)[1].split("</pre>", 1)[0]))
    return {
        "page": " + ".join(d.name for d in dirs),
        "episodes": page.n_episodes,
        "images": page.n_images,
        "MB": round(page.size / 1e6, 1),
        "build_s": round(build_s, 1),
        "build_cpu_s": round(build_cpu_s, 1),
        "load_ms": int(statistics.median(loads)),
        "open_ms": round(got["open"]),
        "open_steps": got["cards"],
        "filter_ms": round(got["filter"]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("pages", nargs="+", help="a run directory, or two joined by '+' (side by side)")
    ap.add_argument("--repeat", type=int, default=3, help="loads per page (the median is shown)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for k, spec in enumerate(args.pages):  # each row as soon as it is measured
            work = Path(tmp) / str(k)
            work.mkdir()
            row = measure(spec, args.repeat, work)
            if k == 0:
                print("| " + " | ".join(row) + " |")
                print("|" + "---|" * len(row))
            print("| " + " | ".join(str(v) for v in row.values()) + " |", flush=True)


if __name__ == "__main__":
    main()
