"""Where the service's files are: the browser page (static/).

The repository keeps the page in its top-level static/ folder; a wheel carries it as server/static/
(pyproject.toml maps it), so an installed service finds it without the checkout.
"""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def static_dir() -> Path:
    """server/static/ in an installed wheel, else the checkout's static/ beside the server package."""
    installed = _HERE / "static"
    return installed if (installed / "index.html").is_file() else _HERE.parent / "static"


STATIC_DIR = static_dir()
