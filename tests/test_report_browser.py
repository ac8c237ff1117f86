"""The reports of a run, a sweep and a tune opened from file:// in headless Chromium.

Chromium comes from the operating system's packages (``/usr/bin/chromium``;
``.ci/run`` installs it when it is missing), driven by Playwright with that
executable (no downloaded browser). Every request the page makes is
recorded: a self-contained page asks only for itself.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from spa_mj.report import REPORT, write_report
from tests.test_report import make_large_sweep, make_run, make_sweep, make_tune

CHROMIUM = Path("/usr/bin/chromium")

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium (install the chromium package: "
                       "apt-get install chromium chromium-driver; .ci/run does)"),
]

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from playwright import sync_api  # in the test extra: missing, these tests fail rather than skip

    profile = tmp_path_factory.mktemp("chromium-profile")  # a fresh --user-data-dir
    with sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(str(profile), executable_path=str(CHROMIUM), headless=True,
                                                   args=FLAGS, viewport={"width": 1200, "height": 900})
        yield ctx
        ctx.close()


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    base = tmp_path_factory.mktemp("browser")
    run, sweep, tune = make_run(base / "a", plots=True), make_sweep(base), make_tune(base)
    write_report(tune)
    large = make_large_sweep(base, sweep)
    write_report(large)
    return {"run": run / REPORT, "sweep": sweep / REPORT, "tune": tune / REPORT, "large": large / REPORT}


class Opened:
    """A page opened from file://, with its console errors and every request it made."""

    def __init__(self, ctx, path: Path):
        self.path = path
        self.page = ctx.new_page()
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(path.as_uri(), wait_until="load")

    def close(self):
        self.page.close()


@pytest.fixture
def open_page(browser):
    opened = []

    def do(path: Path) -> Opened:
        o = Opened(browser, path)
        opened.append(o)
        return o

    yield do
    for o in opened:
        o.close()


_SIZES = """() => Array.from(document.querySelectorAll('img, svg')).map(e => {
  const r = e.getBoundingClientRect();
  return {tag: e.tagName, w: r.width, h: r.height,
          ok: e.tagName !== 'IMG' || (e.complete && e.naturalWidth > 0 && e.naturalHeight > 0)};
})"""


def _check_rendered(o: Opened, n_min: int) -> None:
    sizes = o.page.evaluate(_SIZES)
    assert len(sizes) >= n_min
    for s in sizes:
        assert s["ok"] and s["w"] > 0 and s["h"] > 0, s
    assert o.errors == []
    assert all(u.startswith("data:") or u == o.path.as_uri() for u in o.requests), o.requests


def _not_blank(o: Opened) -> float:
    """The pixel variance of a full-page screenshot (grey levels 0..255)."""
    import numpy as np
    from PIL import Image

    png = o.page.screenshot(full_page=True)
    grey = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    return float(grey.var())


def _column(o: Opened, table: str, col: int) -> list:
    return o.page.evaluate("""([t, c]) => Array.from(document.querySelectorAll(t + ' tbody tr')).map(r => {
        const v = r.cells[c].getAttribute('data-v'); return v === null || v === '' ? null : parseFloat(v); })""",
                           [table, col])


def _check_sorts(o: Opened, table: str, header: str) -> None:
    heads = o.page.evaluate(f"() => Array.from(document.querySelectorAll('{table} thead th')).map(h => h.textContent)")
    col = next(i for i, h in enumerate(heads) if h.startswith(header))
    before = _column(o, table, col)
    assert len([v for v in before if v is not None]) >= 2
    th = o.page.locator(f"{table} thead th").nth(col)
    th.click()
    up = _column(o, table, col)
    nums = [v for v in up if v is not None]
    assert nums == sorted(nums) and sorted(nums) == sorted(v for v in before if v is not None)
    assert up[len(nums):] == [None] * (len(up) - len(nums))  # the missing values last
    th.click()
    down = [v for v in _column(o, table, col) if v is not None]
    assert down == sorted(nums, reverse=True)


def _check_point_links(o: Opened, table: str) -> int:
    hrefs = o.page.evaluate(f"() => Array.from(document.querySelectorAll('{table} a[href^=\"#\"]')).map(a => "
                            "a.getAttribute('href'))")
    assert hrefs
    missing = o.page.evaluate("(hs) => hs.filter(h => !document.getElementById(h.slice(1)))", hrefs)
    assert missing == []
    last = hrefs[-1]
    o.page.locator(f'{table} a[href="{last}"]').click()
    assert o.page.evaluate("() => location.hash") == last
    top = o.page.evaluate("(h) => document.getElementById(h.slice(1)).getBoundingClientRect().top", last)
    assert abs(top) < 5 or o.page.evaluate("() => window.innerHeight + window.scrollY >= document.body.scrollHeight - 2")
    return len(hrefs)


def _check_folder_links(o: Opened) -> None:
    """Every relative link to a file or folder resolves on disk."""
    hrefs = o.page.evaluate("() => Array.from(document.querySelectorAll('a[href]')).map(a => a.href)")
    files = [h for h in hrefs if h.startswith("file://") and "#" not in h]
    for h in files:
        assert os.path.exists(unquote(urlparse(h).path)), h


def test_run_report_in_the_browser(reports, open_page):
    o = open_page(reports["run"])
    _check_rendered(o, n_min=4)
    _check_folder_links(o)
    assert o.page.locator("tr.diff").count() == 2  # sim.t_final and sim.t_steady
    assert _not_blank(o) > 200


def test_sweep_report_in_the_browser(reports, open_page):
    o = open_page(reports["sweep"])
    _check_rendered(o, n_min=1)
    _check_sorts(o, "#points-table", "rms_error_ss")
    assert _check_point_links(o, "#points-table") == 4
    _check_folder_links(o)
    assert o.page.locator("#points-table tr.bad").count() == 2
    assert _not_blank(o) > 200


def test_tune_report_in_the_browser(reports, open_page):
    o = open_page(reports["tune"])
    _check_rendered(o, n_min=2)
    _check_sorts(o, "#trials-table", "number")
    _check_folder_links(o)
    assert _not_blank(o) > 200


def test_large_study_loads_fast(reports, open_page):
    o = open_page(reports["large"])
    ms = o.page.evaluate("() => { const n = performance.getEntriesByType('navigation')[0]; "
                         "return n.loadEventEnd - n.startTime; }")
    print(f"1000-point page: loaded in {ms:.0f} ms")
    assert 0 < ms < 2000, f"the 1000-point page took {ms:.0f} ms to load"
    assert o.errors == []
    assert _check_point_links(o, "#points-table") == 1000
    t0 = o.page.evaluate("() => performance.now()")
    _check_sorts(o, "#points-table", "rms_error_ss")
    assert o.page.evaluate("() => performance.now()") - t0 < 5000

