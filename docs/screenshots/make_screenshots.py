"""Regenerate the report screenshots in this folder (low resolution, committed).

    python docs/screenshots/make_screenshots.py [--full]

Runs the quick demo (``--full``: the README's demo) into a temporary folder, opens its
``index.html`` in headless Chromium (Debian's ``chromium`` package) and saves the top of the
report and the LISA section as PNGs of at most 700 px width.
"""

import argparse
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1] / "tests"))


def main() -> int:
    import browser
    from PIL import Image

    from epitool.demo import run_demo

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the README's demo instead of the quick one")
    args = ap.parse_args()
    if not browser.chromium():
        print("chromium not found: apt-get install chromium", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        run_demo(out, quick=not args.full, quiet=True)
        for name, height in (("report_top.png", 1800), ("report_full.png", 7000)):
            raw = Path(tmp) / name
            browser.screenshot(out / "index.html", raw, height=height)
            im = Image.open(raw)
            im.thumbnail((700, 700 * im.height // im.width))
            im.convert("P", palette=Image.ADAPTIVE, colors=128).save(HERE / name, optimize=True)
            print(f"{HERE / name}: {im.width} x {im.height}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
