"""Save a screenshot of a live monitor's page (docs/monitor.png is made with it; see docs/monitor.md).

    python -m launch.monitor_screenshot http://127.0.0.1:8765/ docs/monitor.png --episodes 30

Waits until the page shows ``--episodes`` episodes, then saves a PNG of the page in headless Chromium (the
system's chromium and chromedriver, driven by selenium from the test extra), reduced to a 256-colour palette.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="monitor_screenshot", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("url")
    parser.add_argument("out", type=Path)
    parser.add_argument("--episodes", type=int, default=1, help="wait until the page shows this many episodes")
    parser.add_argument("--timeout-s", type=float, default=600.0)
    parser.add_argument("--size", default="1500,1150", help="window width,height in pixels")
    args = parser.parse_args(argv)
    chromium, driver_path = shutil.which("chromium") or shutil.which("chromium-browser"), shutil.which("chromedriver")
    if not chromium or not driver_path:
        parser.error("needs chromium and chromedriver (apt-get install chromium chromium-driver)")
    from PIL import Image
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={args.size}"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(driver_path), options=opts)
    try:
        deadline = time.monotonic() + args.timeout_s
        while True:
            try:
                driver.get(args.url)
                break
            except Exception:  # noqa: BLE001 - the monitor is not serving yet
                if time.monotonic() > deadline:
                    raise
                time.sleep(1.0)
        shown = 0
        while shown < args.episodes:
            if time.monotonic() > deadline:
                print(f"the page showed {shown} episodes, not {args.episodes}, within {args.timeout_s:.0f} s",
                      file=sys.stderr)
                return 1
            time.sleep(0.5)
            shown = driver.execute_script("const s = window.monitor && window.monitor.state.series.env;"
                                          " return s ? s.episode.length : 0")
        time.sleep(0.5)   # the last update drawn
        args.out.parent.mkdir(parents=True, exist_ok=True)
        driver.save_screenshot(str(args.out))
    finally:
        driver.quit()
    Image.open(args.out).convert("RGB").quantize(256).save(args.out, optimize=True)
    print(f"{args.out}: {args.out.stat().st_size / 1000:.0f} kB, {shown} episodes")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
