"""Open a page in headless Chromium (Debian's `chromium`, installed by .ci/run): which images loaded, and a
screenshot."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

PROBE = """<script>window.addEventListener("load", () => {
  const images = [...document.images];
  const loaded = images.filter((i) => i.complete && i.naturalWidth > 0).map((i) => i.getAttribute("src"));
  document.body.setAttribute("data-images", JSON.stringify({loaded, total: images.length}));
});</script>"""


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        raise RuntimeError("headless Chromium is needed: apt-get install chromium (.ci/run does)")
    return path


def _run(*args: str) -> str:
    command = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files",
               "--virtual-time-budget=10000", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=180, check=True).stdout


def images_loaded(page: Path) -> tuple[list[str], int]:
    """(the src of every image that the browser decoded, the number of <img> on the page)."""
    import json

    probe = page.with_name(f".probe-{page.name}")  # beside the page, so relative image paths resolve
    probe.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    try:
        dom = _run("--dump-dom", probe.resolve().as_uri())
    finally:
        probe.unlink()
    found = re.search(r'data-images="([^"]*)"', dom)
    if found is None:
        raise AssertionError("the page's load event never fired in headless Chromium")
    result = json.loads(found.group(1).replace("&quot;", '"'))
    return result["loaded"], result["total"]


def screenshot(page: Path, out: Path, width: int = 1280, height: int = 4000) -> Path:
    _run(f"--screenshot={out.resolve()}", f"--window-size={width},{height}", page.resolve().as_uri())
    return out
