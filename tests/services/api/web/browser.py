"""Headless Chromium for the dashboard tests: launch, console capture, sign-in, canvas pixels.

Debian's Chromium (``apt-get install chromium``) is driven by Playwright for Python; Playwright's
own browser download cannot work here. A missing Chromium fails the test, it never skips.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.harness import REPO

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
]
ARTIFACTS = REPO / "test-artifacts" / "dashboard"


def launch(playwright):
    if not Path(CHROMIUM).exists():
        pytest.fail(f"Chromium is not installed at {CHROMIUM}: apt-get install -y chromium (make system-deps)")
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)


class ConsoleLog:
    """Every console error and uncaught exception of the pages it watches."""

    def __init__(self):
        self.errors: list[str] = []

    def watch(self, page) -> None:
        page.on("console", lambda m: m.type == "error" and self.errors.append(f"{page.url}: {m.text}"))
        page.on("pageerror", lambda e: self.errors.append(f"{page.url}: uncaught {e}"))

    def assert_clean(self) -> None:
        assert not self.errors, "console errors:\n" + "\n".join(self.errors)


def screenshot(page, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.evaluate("window.scrollTo(0, 0)")  # the sticky top bar stays at the top of a full-page shot
    page.screenshot(path=str(path), full_page=True)
    return path


def sign_in(page, base_url: str, token: str) -> None:
    page.goto(f"{base_url}/signin")
    page.fill("#token", token)
    page.click("form.signin button[type=submit]")
    page.wait_for_selector(".who-name")


# The share of a canvas's pixels that differ from its most common colour (its background):
# 0 for a blank canvas. Works for 2D and WebGL canvases (drawn with preserveDrawingBuffer).
CANVAS_INK_JS = """
(sel) => {
  const src = document.querySelector(sel);
  if (!src || !src.width || !src.height) return -1;
  const c = document.createElement('canvas');
  c.width = src.width; c.height = src.height;
  const ctx = c.getContext('2d');
  ctx.drawImage(src, 0, 0);
  const d = ctx.getImageData(0, 0, c.width, c.height).data;
  const counts = new Map();
  for (let i = 0; i < d.length; i += 16) {
    const k = (d[i] >> 3) << 10 | (d[i + 1] >> 3) << 5 | (d[i + 2] >> 3);
    counts.set(k, (counts.get(k) || 0) + 1);
  }
  let top = 0;
  for (const v of counts.values()) top = Math.max(top, v);
  return 1 - top / (d.length / 16);
}
"""


def canvas_ink(page, selector: str) -> float:
    return page.evaluate(CANVAS_INK_JS, selector)
