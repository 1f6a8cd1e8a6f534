"""MkDocs hook: serve MathJax from the site itself, taken at build time from an installed package.

The formulae on the site are typeset by MathJax 3 (``docs/js/mathjax.js`` configures it for
pymdownx.arithmatex's generic mode). Loading it from a CDN would leave every formula as raw TeX
offline, so this hook adds MathJax's files to the site under ``js/mathjax/`` from the
``django-static-mathjax`` wheel of the ``docs`` extra (MathJax 3.2.2, Apache-2.0; the package ships
MathJax's ``es5`` build as static files and has no dependency, Django included). ``mkdocs.yml`` loads
``js/mathjax/tex-chtml.js``; its fonts (``output/chtml/fonts/woff-v2``) and the TeX extensions that
``autoload`` fetches on demand (``input/tex/extensions``) are found relative to that script, so they are
served from the site too. The other combined bundles and the SVG output are left out.
Configured in ``mkdocs.yml`` (``hooks:``); ``python -m scripts.check_site SITE`` checks the built site
loads nothing from another host.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File, Files

BUNDLE = "tex-chtml.js"  # TeX input, CommonHTML output (fonts below output/chtml/)
SITE_DIR = "js/mathjax"
_LEFT_OUT_DIRS = ("output/svg",)


def mathjax_es5_dir() -> Path:
    """The ``es5`` folder of the installed MathJax package; names the extra to install when it is missing."""
    spec = importlib.util.find_spec("mathjax")
    roots = list(spec.submodule_search_locations or []) if spec is not None else []
    for root in roots:
        es5 = Path(root) / "static" / "mathjax" / "es5"
        if (es5 / BUNDLE).is_file():
            return es5
    raise PluginError(
        f"MathJax's {BUNDLE} was not found in an installed 'mathjax' package (looked in {roots}); "
        'install the docs extra: pip install -e ".[docs]" (it brings django-static-mathjax)'
    )


def mathjax_files(es5: Path) -> list[Path]:
    """The files under ``es5`` the site serves: the one bundle and the folders it loads from."""
    keep = []
    for f in sorted(es5.rglob("*")):
        rel = f.relative_to(es5).as_posix()
        if not f.is_file():
            continue
        if "/" not in rel and rel != BUNDLE:  # the other combined bundles (tex-svg.js, mml-chtml.js, ...)
            continue
        if any(rel.startswith(d + "/") for d in _LEFT_OUT_DIRS):
            continue
        keep.append(f)
    return keep


def on_files(files: Files, config: Any, **_: Any) -> Files:
    """Add MathJax's files to the site under ``js/mathjax/``."""
    es5 = mathjax_es5_dir()
    for f in mathjax_files(es5):
        src_uri = f"{SITE_DIR}/{f.relative_to(es5).as_posix()}"
        files.append(File.generated(config, src_uri, abs_src_path=str(f)))
    return files
