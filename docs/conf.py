"""Sphinx configuration for the safe-manip documentation (``make docs``).

The build is offline: no intersphinx, no theme or extension fetched at build time. The
Examples page (``examples.md``) is generated here from ``../examples/*.py`` on every build.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path
from typing import Any

from sphinx.util import logging

logger = logging.getLogger(__name__)

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))

project = "safe-manip"
author = "safe-manip developers"
copyright = "safe-manip developers"
release = "0.1.0"
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

html_theme = "alabaster"
html_title = "safe-manip"
html_static_path: list[str] = []

# -- MyST (Markdown pages) -------------------------------------------------------------------
myst_heading_anchors = 3

# -- autodoc / napoleon ----------------------------------------------------------------------
autodoc_default_options = {
    "members": True,
    "member-order": "bysource",
    "show-inheritance": True,
}
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented_params"
autodoc_class_signature = "mixed"
autoclass_content = "class"

napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_include_init_with_doc = False
napoleon_include_private_with_doc = False
napoleon_include_special_with_doc = False
napoleon_use_admonition_for_examples = False
napoleon_use_admonition_for_notes = False
napoleon_use_ivar = False
napoleon_use_param = True
napoleon_use_rtype = True
napoleon_preprocess_types = False
napoleon_attr_annotations = True

# MathJax is referenced from its CDN by the HTML pages (read at view time, not at build time).


def _skip_member(app: Any, what: str, name: str, obj: Any, skip: bool, options: Any) -> bool | None:
    """Document every object once, where it is defined.

    - A ``NamedTuple`` field's accessor only has the generated docstring "Alias for field number
      N"; the class docstring's ``Attributes:`` section (rendered by napoleon) already describes
      the field, and documenting both is a duplicate object description.
    - A class or function a module re-exports from another ``safe_manip`` module (in its
      ``__all__``, e.g. ``safe_manip.robot.ToolKinematics`` from ``safe_manip.arm``) is left to
      the page of the module that defines it. The API pages are named ``api/<module>``.
    """
    doc = getattr(obj, "__doc__", None) or ""
    if what in {"class", "exception"} and doc.startswith("Alias for field number"):
        return True
    if what == "module" and (isinstance(obj, type) or callable(obj)):
        docname = app.env.current_document.docname
        page_module = docname.removeprefix("api/")
        defined_in = getattr(obj, "__module__", None) or ""
        if (
            docname.startswith("api/")
            and defined_in.startswith("safe_manip")
            and defined_in != page_module
        ):
            return True
    return None


def _public_modules(package: Path = ROOT / "safe_manip") -> list[str]:
    """Dotted names of the package's public modules and subpackages (no ``_`` prefix)."""
    names = []
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if not any(part.startswith("_") for part in parts):
            names.append(".".join(parts))
    return names


def _check_api_pages(app: Any) -> None:
    """Warn (an error under ``-W``) about a public module without its ``api/<module>`` page."""
    pages = {path.stem for path in (DOCS / "api").glob("*.md")}
    for name in _public_modules():
        if name != "safe_manip" and name not in pages:
            logger.warning("module %s has no API page docs/api/%s.md", name, name)


def setup(app: Any) -> None:
    app.connect("autodoc-skip-member", _skip_member)
    app.connect("builder-inited", _check_api_pages)


# -- Examples page ---------------------------------------------------------------------------
def _title(path: Path) -> str:
    """The first line of a script's module docstring, or its file name."""
    try:
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
    except (OSError, SyntaxError, UnicodeDecodeError):
        doc = None
    first = doc.strip().splitlines()[0].strip().rstrip(".") if doc and doc.strip() else ""
    return first or path.name


def write_examples_page(
    examples: Path = ROOT / "examples", out: Path = DOCS / "examples.md"
) -> None:
    """Write ``examples.md``: one section with a ``literalinclude`` per ``examples/*.py``.

    The file is rewritten only when its text changes, so an unchanged tree does not force a
    rebuild of the page.
    """
    scripts = sorted(examples.glob("*.py")) if examples.is_dir() else []
    lines = [
        "# Examples",
        "",
        "<!-- Generated by docs/conf.py from examples/*.py at build time; do not edit. -->",
        "",
    ]
    if not scripts:
        lines += ["There are no example scripts yet (`examples/*.py`).", ""]
    for script in scripts:
        rel = Path("..") / script.relative_to(ROOT)
        lines += [
            f"## {_title(script)}",
            "",
            f"`{script.relative_to(ROOT).as_posix()}`",
            "",
            f"```{{literalinclude}} {rel.as_posix()}",
            ":language: python",
            ":linenos:",
            "```",
            "",
        ]
    text = "\n".join(lines)
    if not out.exists() or out.read_text(encoding="utf-8") != text:
        out.write_text(text, encoding="utf-8")


write_examples_page()
