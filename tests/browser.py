"""Open a report in headless Chromium (Debian's package) and report what loaded.

Used by the tests when ``chromium`` is on the PATH (``.ci/run`` installs it where the
machine allows). The page is a copy of the report with a script that, after load, records
for every image whether it decoded (``complete`` and a natural width) into an attribute of
``<body>``; Chromium's ``--dump-dom`` prints the DOM after the scripts ran.
"""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]

_PROBE = """<script>
window.addEventListener('load', () => {
  const imgs = [...document.images].map(i => [i.getAttribute('src'), i.complete && i.naturalWidth > 0]);
  document.body.setAttribute('data-images', JSON.stringify(imgs));
});
</script></body>"""


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def image_status(index_html: Path, timeout: float = 120) -> list[tuple[str, bool]]:
    """``[(src, loaded)]`` for every ``<img>`` of the page, as Chromium rendered it."""
    index_html = Path(index_html)
    probe = index_html.with_name("_browser_check.html")
    probe.write_text(index_html.read_text().replace("</body>", _PROBE))
    try:
        with tempfile.TemporaryDirectory() as prof:
            out = subprocess.run([chromium(), *FLAGS, f"--user-data-dir={prof}",
                                  "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                                 capture_output=True, text=True, timeout=timeout)
    finally:
        probe.unlink()
    m = re.search(r'data-images="([^"]*)"', out.stdout)
    if m is None:
        raise AssertionError(f"Chromium did not run the probe: {out.stderr[-500:]}")
    return [tuple(x) for x in json.loads(html.unescape(m.group(1)))]


def screenshot(index_html: Path, png: Path, width: int = 1100, height: int = 2400, timeout: float = 120):
    """A PNG screenshot of the page (``--screenshot``) at ``width`` x ``height`` CSS pixels."""
    with tempfile.TemporaryDirectory() as prof:
        subprocess.run([chromium(), *FLAGS, f"--user-data-dir={prof}", "--hide-scrollbars",
                        f"--window-size={width},{height}", "--virtual-time-budget=10000",
                        f"--screenshot={png}", Path(index_html).as_uri()],
                       capture_output=True, text=True, timeout=timeout, check=True)
    return png
