"""Math rendered when the documentation is built: LaTeX to MathML (latex2mathml).

Browsers draw MathML themselves, so the pages show their formulas without JavaScript and
without a network (MathJax from a CDN leaves raw LaTeX on a page read offline). Registered
as the HTML math renderer ``mathml`` (``html_math_renderer = "mathml"``).
"""

from docutils import nodes
from latex2mathml.converter import convert
from sphinx.errors import ExtensionError


def _mathml(latex, display):
    try:
        return convert(latex.strip(), display="block" if display else "inline")
    except Exception as exc:  # noqa: BLE001 - name the formula that does not convert
        raise ExtensionError(f"mathml: cannot convert {latex!r}: {exc}") from exc


def visit_math(self, node):
    self.body.append(f'<span class="math">{_mathml(node.astext(), False)}</span>')
    raise nodes.SkipNode


def visit_displaymath(self, node):
    if node.get("label"):
        self.body.append(f'<span class="eqno">({node["number"]})</span>')
    self.body.append(f'<div class="math">{_mathml(node.astext(), True)}</div>')
    raise nodes.SkipNode


def setup(app):
    app.add_html_math_renderer("mathml", inline_renderers=(visit_math, None),
                               block_renderers=(visit_displaymath, None))
    return {"parallel_read_safe": True, "parallel_write_safe": True}
