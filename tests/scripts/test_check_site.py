"""scripts.check_site (run by CI on the built docs site) and the hook that serves MathJax locally."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from scripts.check_site import check_html, check_site, main

ROOT = Path(__file__).resolve().parents[2]

# What pymdownx.arithmatex made of a `$$` line inside a paragraph (docs/envs/acc.md before the fix):
# inline maths between two literal dollar signs.
BROKEN_DISPLAY = (
    '<p>input the wheel force <span class="arithmatex">\\(F\\)</span> (N):\n'
    '$<span class="arithmatex">\\(\\dot p = v\\)</span>$</p>'
)
GOOD_DISPLAY = '<p>input the wheel force:</p>\n<div class="arithmatex">\\[\\dot p = v\\]</div>'


def _page(body: str, head: str = "") -> str:
    return f"<!doctype html><html><head>{head}</head><body>{body}</body></html>"


def test_display_block_inside_a_paragraph_is_found():
    findings = check_html(_page(BROKEN_DISPLAY))
    assert len(findings) == 1  # one place: the $ before and the $ after the maths element
    assert findings[0].startswith("literal $ outside maths")
    assert "$<math>$" in findings[0]


def test_display_maths_element_passes():
    assert check_html(_page(GOOD_DISPLAY)) == []


def test_unrendered_double_dollar_in_text_is_found():
    assert len(check_html(_page("<p>where $$h = z - z_0$$ holds</p>"))) == 2  # both $$


def test_dollars_in_code_and_single_dollars_in_text_pass():
    body = "<p>costs $5 a month; set <code>$$</code> or</p><pre><code>echo $$ $HOME</code></pre>"
    assert check_html(_page(body)) == []


def test_dollar_inside_a_maths_element_passes():
    assert check_html(_page('<span class="arithmatex">\\(\\$\\$ x\\)</span>')) == []


@pytest.mark.parametrize(
    "head",
    [
        '<script src="https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js"></script>',
        '<link rel="stylesheet" href="https://fonts.googleapis.com/css?family=Roboto">',
        '<link rel="preconnect" href="https://fonts.gstatic.com" crossorigin>',
        '<script src="//cdn.example.org/x.js"></script>',
        "<style>@font-face { src: url('https://fonts.gstatic.com/r.woff2') }</style>",
        '<style>@import "http://example.org/a.css";</style>',
    ],
)
def test_remote_scripts_styles_and_fonts_are_found(head):
    findings = check_html(_page("<p>x</p>", head))
    assert len(findings) == 1
    assert "another host" in findings[0]


def test_local_assets_and_outgoing_links_pass():
    head = (
        '<script src="../js/mathjax/tex-chtml.js"></script><link rel="stylesheet" href="../a.css">'
        '<link rel="canonical" href="https://example.org/page/">'
    )
    body = '<a href="https://github.com/">repository</a><img src="../img/x.png">'
    assert check_html(_page(body, head)) == []


def test_check_site_reads_pages_and_css(tmp_path, capsys):
    (tmp_path / "page").mkdir()
    (tmp_path / "page" / "index.html").write_text(_page(BROKEN_DISPLAY), encoding="utf-8")
    (tmp_path / "index.html").write_text(_page(GOOD_DISPLAY), encoding="utf-8")
    (tmp_path / "main.css").write_text("a { background: url(https://example.org/b.png) }", encoding="utf-8")
    findings = check_site(tmp_path)
    assert [f.split(":")[0] for f in findings] == ["page/index.html", "main.css"]
    assert main([str(tmp_path)]) == 1
    assert len(capsys.readouterr().out.splitlines()) == 2
    (tmp_path / "page" / "index.html").write_text(_page(GOOD_DISPLAY), encoding="utf-8")
    (tmp_path / "main.css").write_text("a { background: url(../b.png) }", encoding="utf-8")
    assert main([str(tmp_path)]) == 0
    assert capsys.readouterr().out == ""


def test_check_site_finds_a_local_script_the_site_lacks(tmp_path):
    head = '<script src="../js/mathjax/tex-chtml.js?v=1"></script><link rel="stylesheet" href="/a.css">'
    (tmp_path / "page").mkdir()
    (tmp_path / "page" / "index.html").write_text(_page("<p>x</p>", head), encoding="utf-8")
    findings = check_site(tmp_path)
    assert findings == [
        "page/index.html: loads a file the site lacks: ../js/mathjax/tex-chtml.js?v=1",
        "page/index.html: loads a file the site lacks: /a.css",
    ]
    (tmp_path / "js" / "mathjax").mkdir(parents=True)
    (tmp_path / "js" / "mathjax" / "tex-chtml.js").write_text("//", encoding="utf-8")
    (tmp_path / "a.css").write_text("", encoding="utf-8")
    assert check_site(tmp_path) == []


def test_check_site_rejects_a_missing_folder(tmp_path):
    with pytest.raises(ValueError, match=r"site=.*not a folder"):
        check_site(tmp_path / "nowhere")


def test_mathjax_hook_serves_the_bundle_its_fonts_and_extensions():
    pytest.importorskip("mathjax", reason="the docs extra (django-static-mathjax) is not installed")
    spec = importlib.util.spec_from_file_location(
        "mathjax_assets", ROOT / "docs" / "_ext" / "mathjax_assets.py"
    )
    assert spec is not None and spec.loader is not None
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    es5 = hook.mathjax_es5_dir()
    rel = {f.relative_to(es5).as_posix() for f in hook.mathjax_files(es5)}
    assert hook.BUNDLE in rel
    assert "input/tex/extensions/boldsymbol.js" in rel  # fetched by autoload on demand
    assert any(r.startswith("output/chtml/fonts/woff-v2/") and r.endswith(".woff") for r in rel)
    assert not any("/" not in r and r != hook.BUNDLE for r in rel)  # no second combined bundle
    mkdocs_yml = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    assert f"{hook.SITE_DIR}/{hook.BUNDLE}" in mkdocs_yml
