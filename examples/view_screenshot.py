"""A screenshot of the Rerun view of a recorded flight, from Rerun's own viewer run headless.

    python examples/view_screenshot.py RUN_DIR/X.rrd OUT.png --flight case1_ismc --at 12.5 [--run-json RUN_DIR/run.json]

Opens the recording in ``rerun --headless`` (``rerun.Viewer.spawn(headless=True)``; it needs a wgpu
adapter: a software one such as Mesa's lavapipe, Debian package mesa-vulkan-drivers, will do), pauses
the ``sim_time`` cursor ``--at`` sim seconds after the flight's sequence start (``t0_us`` of run.json;
0 without it) and saves the window as a PNG.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import rerun as rr


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("rrd")
    p.add_argument("png")
    p.add_argument("--flight", default="case1_ismc")
    p.add_argument("--at", type=float, default=12.5, help="sim seconds after the sequence start")
    p.add_argument("--run-json", default=None)
    p.add_argument("--size", default="1600x900")
    p.add_argument("--rerun", default=shutil.which("rerun") or str(Path(sys.executable).with_name("rerun")),
                   help="the viewer binary (default: the one beside this Python)")
    args = p.parse_args(argv)
    t0_us = 0
    if args.run_json:
        t0_us = json.loads(Path(args.run_json).read_text())["flights"][args.flight]["t0_us"]
    viewer = rr.Viewer.spawn(headless=True, port=9877, hide_welcome_screen=True, executable_path=args.rerun,
                             extra_args=["--window-size", args.size])
    try:
        viewer.open(str(Path(args.rrd).resolve()))
        time.sleep(3.0)  # loaded: the file is small
        viewer.set_time("sim_time", duration=np.timedelta64(t0_us + round(args.at * 1e6), "us"), play_state="paused")
        time.sleep(1.0)
        viewer.save_screenshot(str(Path(args.png).resolve()))
    finally:
        viewer.quit()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
