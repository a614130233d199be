"""Headless Chromium: a screenshot or the rendered DOM of a replay page, without any driver.

This is how the viewer is tested as a person sees it, and how the README's screenshot is made
(``scripts/viewer_screenshot.py``). Chromium comes from the system's packages (Debian:
``apt-get install chromium``); ``SAFE_MANIP_CHROMIUM`` names another executable. WebGL runs on
SwiftShader, Chromium's software renderer, so no GPU or display is needed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

from ..exceptions import BrowserError

__all__ = ["BROWSER_NAMES", "dump_dom", "find_chromium", "screenshot"]

#: Executables tried, in order, after ``$SAFE_MANIP_CHROMIUM``.
BROWSER_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")

# Headless, offline, no profile state, software WebGL (without which the canvas stays blank).
_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)


def find_chromium() -> str | None:
    """The Chromium executable: ``$SAFE_MANIP_CHROMIUM``, else the first of
    :data:`BROWSER_NAMES` on ``PATH``; ``None`` if there is none."""
    override = os.environ.get("SAFE_MANIP_CHROMIUM")
    if override:
        return shutil.which(override) or (override if Path(override).is_file() else None)
    for name in BROWSER_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def _run(
    page: str | os.PathLike[str],
    action: Sequence[str],
    *,
    size: tuple[int, int],
    fragment: str,
    browser: str | None,
    timeout: float,
) -> subprocess.CompletedProcess[str]:
    executable = browser or find_chromium()
    if executable is None:
        raise BrowserError(
            "",
            "no Chromium found (tried $SAFE_MANIP_CHROMIUM and "
            f"{', '.join(BROWSER_NAMES)}); install it, e.g. `apt-get install chromium`",
        )
    url = Path(page).resolve().as_uri() + (f"#{fragment}" if fragment else "")
    width, height = size
    with tempfile.TemporaryDirectory(prefix="safe-manip-chromium-") as profile:
        command = [
            executable,
            *_FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={width},{height}",
            # Run the page's timers and promises (the module import) before the capture.
            "--virtual-time-budget=5000",
            *action,
            url,
        ]
        try:
            done = subprocess.run(
                command, capture_output=True, text=True, timeout=timeout, check=False
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise BrowserError(executable, f"could not render {url}: {exc}") from exc
    if done.returncode != 0:
        tail = "\n".join(done.stderr.strip().splitlines()[-5:])
        raise BrowserError(executable, f"exited with {done.returncode} on {url}:\n{tail}")
    return done


def screenshot(
    page: str | os.PathLike[str],
    png: str | os.PathLike[str],
    *,
    size: tuple[int, int] = (1400, 860),
    fragment: str = "",
    browser: str | None = None,
    timeout: float = 120.0,
) -> Path:
    """Render ``page`` in headless Chromium and save a PNG of the window.

    Args:
        page: the HTML file.
        png: the image to write.
        size: window (width, height) [px].
        fragment: the page address's fragment, e.g. ``"t=2.5&view=all"`` (see
            :mod:`safe_manip.viz.html`).
        browser: the executable; default :func:`find_chromium`.
        timeout: [s] before the browser is given up on.

    Returns:
        The PNG's path.

    Raises:
        BrowserError: if no browser is found, it fails, or it writes no image.
    """
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    png.unlink(missing_ok=True)
    _run(
        page,
        [f"--screenshot={png}"],
        size=size,
        fragment=fragment,
        browser=browser,
        timeout=timeout,
    )
    if not png.is_file():
        raise BrowserError(browser or str(find_chromium()), f"wrote no screenshot {png}")
    return png


def dump_dom(
    page: str | os.PathLike[str],
    *,
    size: tuple[int, int] = (1400, 860),
    fragment: str = "",
    browser: str | None = None,
    timeout: float = 120.0,
) -> str:
    """The DOM of ``page`` after its scripts ran (serialised HTML), as Chromium renders it.

    Arguments and errors as :func:`screenshot`.
    """
    done = _run(
        page, ["--dump-dom"], size=size, fragment=fragment, browser=browser, timeout=timeout
    )
    return done.stdout
