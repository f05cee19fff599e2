"""The report in a real browser: headless Chromium (Debian's ``chromium``; ``.ci/run`` installs
it) renders the page of the sample, the screenshot must not be blank and every figure must have
loaded (decoded, with a natural size).  Without Chromium the test is skipped with the reason,
except under ``CI=true``, where it fails."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import IN_CI, REPO

SAMPLE = REPO / "data" / "sample.npz"
BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
#: Checks, once the page has loaded, that every image decoded; writes the verdict into the DOM
#: (the test's copy of the page only: the report itself has no script).
PROBE = """<script>
window.addEventListener("load", function () {
  var imgs = Array.from(document.images);
  var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0 && i.naturalHeight > 0); });
  var p = document.createElement("pre");
  p.id = "bbhec-probe";
  p.textContent = "images=" + imgs.length + " loaded=" + (imgs.length - bad.length) +
    " sizes=" + imgs.map(function (i) { return i.naturalWidth + "x" + i.naturalHeight; }).join(",");
  document.body.appendChild(p);
});
</script>"""


def _browser() -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    reason = ("headless Chromium is not installed (Debian: apt-get install chromium; .ci/run "
              "installs it)")
    if IN_CI:
        pytest.fail(f"{reason} (CI=true: required)", pytrace=False)
    pytest.skip(reason)


def _run(browser: str, *args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
           "--hide-scrollbars", "--no-first-run", "--disable-extensions", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def report_page(tmp_path_factory, core):
    from test_report import _need

    _need("matplotlib")
    import bbhec
    from bbhec.report import load_inputs, write_report

    d = tmp_path_factory.mktemp("browser")
    sol = bbhec.solve(SAMPLE, {"rel_tol": 0.3, "time_limit_s": 20})
    sol.save_json(d / "sample.result.json")
    return write_report(load_inputs(d / "sample.result.json", corr=SAMPLE), d / "report.html")


def _all_images_load(browser: str, page: Path, tmp_path: Path) -> None:
    """Every figure of ``page`` loaded: the probe's verdict in the DOM after load."""
    n_img = len(re.findall(r"<img ", page.read_text(encoding="utf-8")))
    probed = tmp_path / "probed.html"
    probed.write_text(page.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"),
                      encoding="utf-8")
    res = _run(browser, "--virtual-time-budget=10000", "--dump-dom", probed.as_uri())
    m = re.search(r'<pre id="bbhec-probe">images=(\d+) loaded=(\d+) sizes=([^<]*)</pre>',
                  res.stdout)
    assert m, f"no probe verdict in the DOM (rc {res.returncode}): {res.stderr[-800:]}"
    assert int(m.group(1)) == n_img and int(m.group(2)) == n_img, m.group(0)
    assert all(int(w) >= 200 and int(h) >= 150
               for w, h in (s.split("x") for s in m.group(3).split(",")))


def test_report_renders_in_chromium(report_page, tmp_path):
    from PIL import Image

    browser = _browser()
    page = Path(report_page)
    assert len(re.findall(r"<img ", page.read_text(encoding="utf-8"))) == 6
    _all_images_load(browser, page, tmp_path)

    # The screenshot is not blank: much of it is drawn, in many colours.
    shot = tmp_path / "shot.png"
    res = _run(browser, "--window-size=1200,3000", f"--screenshot={shot}", page.as_uri())
    assert shot.is_file(), f"no screenshot (rc {res.returncode}): {res.stderr[-800:]}"
    im = Image.open(shot).convert("RGB")
    assert im.size == (1200, 3000)
    a = np.asarray(im.resize((300, 750)), dtype=int).reshape(-1, 3)
    drawn = float(np.mean(a.min(axis=1) < 235))
    assert drawn > 0.05, f"only {drawn:.1%} of the screenshot is drawn"
    assert len(np.unique(a, axis=0)) > 200, "the screenshot has too few colours to hold figures"
    # Colour: the figures' blue/green/red lines and bars, not only black text.
    assert int(np.sum(a.max(axis=1) - a.min(axis=1) > 60)) > 200


def test_board_report_renders_in_chromium(tmp_path_factory, core, tmp_path):
    """A result with a board block: its section and figure render and load too."""
    from test_report_board import board_result

    from bbhec.report import load_inputs, write_report

    browser = _browser()
    res, corr = board_result(tmp_path_factory)
    page = write_report(load_inputs(res, corr=corr), tmp_path / "board.html")
    text = page.read_text(encoding="utf-8")
    assert len(re.findall(r"<img ", text)) == 7 and "<h2>Calibration board</h2>" in text
    _all_images_load(browser, page, tmp_path)
    shot = tmp_path / "shot.png"
    res = _run(browser, "--window-size=1200,1800", f"--screenshot={shot}", page.as_uri())
    assert shot.is_file(), f"no screenshot (rc {res.returncode}): {res.stderr[-800:]}"
    # The section is near the top: the per-view bars are drawn, the left-out view's in red.
    from PIL import Image

    a = np.asarray(Image.open(shot).convert("RGB"), dtype=int).reshape(-1, 3)
    assert int(np.sum(np.abs(a - [31, 119, 180]).max(axis=1) < 20)) > 5000  # the blue bars
    assert int(np.sum(np.abs(a - [214, 39, 40]).max(axis=1) < 20)) > 500  # the outlier's bar
