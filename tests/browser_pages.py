"""Open a kerchief HTML page in a real headless Chromium: what the browser decoded and drew.

``open_in_browser`` runs a probe in the page after load (per image its decoded size and how
much of it is inked, the headline's text, the links as the browser resolved them) and takes
a screenshot; ``assert_figures_rendered`` checks every embedded figure decoded and shows.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
from PIL import Image

WIDTH = 1200
# Runs in the page after load: per image its decoded size and how much of it is not white
# (drawn onto a canvas, i.e. as the browser decoded it), the headline's text and where
# things are on the page, the links as the browser resolved them.
PROBE = """<script>
window.addEventListener('load', () => {
  const box = (el) => { const r = el.getBoundingClientRect();
    return [r.left + scrollX, r.top + scrollY, r.width, r.height]; };
  const images = [...document.images].map((img) => {
    let inked = 0, total = 0;
    if (img.naturalWidth > 0) {
      const c = document.createElement('canvas');
      c.width = img.naturalWidth; c.height = img.naturalHeight;
      const g = c.getContext('2d'); g.drawImage(img, 0, 0);
      const d = g.getImageData(0, 0, c.width, c.height).data;
      for (let i = 0; i < d.length; i += 4 * 7) {
        total++; if (d[i + 3] > 0 && Math.min(d[i], d[i + 1], d[i + 2]) < 200) inked++;
      }
    }
    return {alt: img.alt, complete: img.complete, width: img.naturalWidth,
            height: img.naturalHeight, inked: total ? inked / total : 0, box: box(img)};
  });
  const head = document.getElementById('headline');
  const probe = {images, headline: head ? head.innerText : null,
                 headline_box: head ? box(head) : null,
                 height: document.documentElement.scrollHeight,
                 links: [...document.links].map((a) => a.href)};
  const pre = document.createElement('pre'); pre.id = 'probe';
  pre.textContent = JSON.stringify(probe); document.body.appendChild(pre);
});
</script>"""


def _chromium(binary: str, *args: str) -> subprocess.CompletedProcess:
    cmd = [binary, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=True)


def open_in_browser(binary: str, page: Path, shot: Path) -> tuple[dict, np.ndarray]:
    """The probe's findings for ``page`` and a screenshot of the whole page (RGB array)."""
    probed = page.with_name(f".probe-{page.name}")  # beside it: relative links still resolve
    probed.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    dom = _chromium(
        binary, f"--window-size={WIDTH},1000", "--virtual-time-budget=10000", "--dump-dom",
        probed.as_uri(),
    ).stdout  # fmt: skip
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert found, f"the probe did not run in {page}"
    probe = json.loads(found.group(1).replace("&quot;", '"').replace("&amp;", "&"))
    height = int(probe["height"]) + 20
    _chromium(
        binary, f"--window-size={WIDTH},{height}", "--virtual-time-budget=10000",
        f"--screenshot={shot}", probed.as_uri(),
    )  # fmt: skip
    probed.unlink()
    return probe, np.asarray(Image.open(shot).convert("RGB"))


def inked(shot: np.ndarray, box: list[float]) -> float:
    """Fraction of non-white pixels of the screenshot inside ``box`` (x, y, w, h in CSS px)."""
    x, y, w, h = (int(round(v)) for v in box)
    region = shot[y : y + h, x : x + w]
    assert region.size, f"box {box} outside the screenshot {shot.shape}"
    return float(np.mean(region.min(axis=2) < 200))


def image_problem(img: dict, shot: np.ndarray) -> str | None:
    """Why one probed image did not render, or None: not decoded, or blank (decoded or shown)."""
    if not img["complete"] or img["width"] < 100 or img["height"] < 100:
        return f"{img['alt']}: not decoded ({img['width']}x{img['height']})"
    if img["inked"] < 0.02:
        return f"{img['alt']}: blank ({img['inked']:.3f} inked)"
    if inked(shot, img["box"]) < 0.02:
        return f"{img['alt']}: blank on screen"
    return None


def assert_figures_rendered(probe: dict, shot: np.ndarray, html: str, expected: int) -> None:
    embedded = len(re.findall(r'<img src="data:image/png;base64,', html))
    assert embedded == expected and len(probe["images"]) == expected
    problems = [p for p in (image_problem(img, shot) for img in probe["images"]) if p]
    assert not problems, problems
    assert shot.shape[1] == WIDTH
