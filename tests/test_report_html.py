"""report.html in a real browser: headless Chromium (Debian's ``chromium``, which ``make setup``
installs as root) loads the page from a file with the network off, runs its script with no
console error (the page sets ``data-status="ok"`` on ``<body>`` when everything is drawn, its
``window.onerror`` the error otherwise), and its screenshot is not blank. A page with a broken
script is caught by the same checks."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from hopperflow.report import Finding  # noqa: E402
from hopperflow.report import html as rh  # noqa: E402


def _browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


BROWSER = _browser()
needs_browser = pytest.mark.skipif(
    BROWSER is None,
    reason="no Chromium on PATH: `make setup` installs Debian's chromium when run as root with apt-get",
)


class _Plan:
    scale = "test"
    notes = ("a synthetic report",)


def _page(folder: Path) -> Path:
    figs = folder / "figures"
    figs.mkdir(parents=True)
    for k in range(2):
        fig, ax = plt.subplots(figsize=(5, 3))
        ax.plot(np.arange(10), np.arange(10) ** (k + 1), "o-")
        fig.savefig(figs / f"plot{k}.png", dpi=80)
        plt.close(fig)
    rng = np.random.default_rng(0)
    x = rng.uniform(-3, 3, size=(300, 3))
    x[:, 2] = rng.uniform(0, 12, size=300)
    tag = (x[:, 2] > 5) & (x[:, 2] < 6)
    arch = rh.arch_grains(x, 1.5)
    scenes: list[dict[str, Any]] = [
        {"title": "tracers", "frames": [rh._frame(x, np.full(300, 0.5), tag.astype(int), "all"),
                                        rh._frame(x[tag], np.full(int(tag.sum()), 0.5), np.ones(int(tag.sum()), dtype=int), "band")],
         "center": [0, 0, 6], "extent": 14, "colors": ["rgba(150,150,150,0.5)", "#d62728", "#ff7f0e"]},
        {"title": "arch", "frames": [rh._frame(x, np.full(300, 0.5), np.where(arch, 2, 0), "arch")],
         "center": [0, 0, 6], "extent": 14, "colors": ["#999", "#d62728", "#ff7f0e"]},
    ]
    findings = [Finding("Flow rate", "Beverloo <b>", "C = 1 & w = 2", "reproduced")]
    return rh.write_html(folder, _Plan(), findings, _Plan.notes, extra_scenes=scenes)


def _load(page: Path, tmp: Path) -> tuple[str, str, Path]:
    assert BROWSER is not None
    shot = tmp / "shot.png"
    common = [BROWSER, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
              f"--user-data-dir={tmp / 'profile'}", "--enable-logging=stderr", "--v=0",
              "--proxy-server=127.0.0.1:9", "--virtual-time-budget=10000", "--window-size=1200,1400"]
    dom = subprocess.run([*common, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    subprocess.run([*common, f"--screenshot={shot}", page.as_uri()], capture_output=True, text=True, timeout=120)
    return dom.stdout, dom.stderr, shot


def _console_errors(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "CONSOLE" in ln and re.search(r"error|uncaught", ln, re.I)]


def test_the_page_is_self_contained(tmp_path: Path) -> None:
    page = _page(tmp_path)
    text = page.read_text()
    assert not re.search(r"""(src|href)\s*=\s*['"]?(https?:)?//""", text)  # nothing fetched
    assert "<b>" not in text.split("<table>")[1].split("</table>")[0]  # findings are escaped
    assert text.count("data:image/png;base64,") == 2
    assert page.stat().st_size < 3_000_000


@needs_browser
def test_chromium_loads_it_without_errors_and_draws(tmp_path: Path) -> None:
    page = _page(tmp_path / "site")
    dom, stderr, shot = _load(page, tmp_path)
    status = re.search(r'<body[^>]*data-status="([^"]*)"', dom)
    assert status is not None, dom[:500] + stderr[-2000:]
    assert status.group(1) == "ok", status.group(1)
    assert _console_errors(stderr) == []
    img = mpimg.imread(shot)
    rgb = img[..., :3]
    assert img.shape[0] > 500 and img.shape[1] > 500
    not_white = np.mean(np.any(rgb < 0.9, axis=-1))
    print(f"\nscreenshot {img.shape[1]}x{img.shape[0]}: {100 * not_white:.1f} % of the pixels not white, std {rgb.std():.3f}")
    assert not_white > 0.02 and rgb.std() > 0.05


@needs_browser
def test_a_broken_page_is_caught(tmp_path: Path) -> None:
    page = _page(tmp_path / "site")
    text = page.read_text().replace("function Scene(canvas,scene){", "function Scene(canvas,scene){ undefinedCall();")
    page.write_text(text)
    dom, _, _ = _load(page, tmp_path)
    status = re.search(r'<body[^>]*data-status="([^"]*)"', dom)
    assert status is not None and status.group(1).startswith("error"), dom[-300:]
