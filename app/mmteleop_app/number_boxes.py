"""How the pages' number boxes behave in the browser, where viser leaves gaps.

Measured in Chromium with viser 1.1.1 (issue 16): typing "-0.2" over "0.6" sent 0 and
then 0.2 (the box is controlled: "-0" is sent as -0 and shown back as "0", so the minus
is gone when the next digit comes); letters are dropped as typed, so "abc" over a
selected value left the box empty, and nothing is sent for an empty box, so the
server cannot answer it; and a disabled slider leaves its number box looking (and
being) editable.

The server still validates every value (clamps, rejects, pushes the applied one back);
what only the browser can do is here, installed once per page by :func:`install`:

* "-", "-0", "-0." are not sent (viser would send -0, which the box then shows as
  "0": the minus was lost as the next digit came);
* in a slider's box (whose range the slider gives), a number out of range is not sent
  as typed: Enter or leaving the box clamps it (so "-0.2" becomes 0, and no 0.2 or
  other half-typed value reaches the loop on the way);
* Enter, or leaving a box, with no number in it (empty, "abc") puts back the last
  number it showed;
* the number box of a disabled slider looks disabled and takes no clicks.

The script is an ``onerror`` handler of an image that cannot load (viser renders
HTML with ``innerHTML``, which runs no ``<script>``); it installs itself once per
page.
"""

from __future__ import annotations

import viser

NUMBER_BOX_JS = (
    "if(!window.mmteleopBoxes){window.mmteleopBoxes=1;"
    "const NUM='input.mantine-NumberInput-input';"
    "const isNum=el=>el&&el.matches&&el.matches(NUM);"
    "const ok=v=>v.trim()!==''&&isFinite(Number(v));"
    "const negZero=v=>/^-0*[.]?0*$/.test(v.trim());"
    "const range=el=>{const row=el.closest('.mantine-Flex-root');"
    "const t=row&&row.querySelector('[role=slider]');if(!t)return null;"
    "const lo=Number(t.getAttribute('aria-valuemin')),hi=Number(t.getAttribute('aria-valuemax'));"
    "return isFinite(lo)&&isFinite(hi)?[lo,hi]:null;};"
    "const put=(el,v)=>{Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,"
    "'value').set.call(el,v);el.dispatchEvent(new Event('input',{bubbles:true}));};"
    "const commit=el=>{const v=el.value.trim(),r=range(el);"
    "if(ok(v)){const x=Number(v),c=r?Math.min(r[1],Math.max(r[0],x)):x;"
    "if(negZero(v)||c!==x||el.dataset.mmOut){el.dataset.mmOut='';put(el,String(c===0?0:c));}"
    "el.dataset.mmLast=el.value;return;}"
    "el.dataset.mmOut='';if(el.dataset.mmLast!==undefined&&ok(el.dataset.mmLast))"
    "put(el,el.dataset.mmLast);};"
    "document.addEventListener('focusin',e=>{const el=e.target;"
    "if(isNum(el)&&ok(el.value))el.dataset.mmLast=el.value;},true);"
    "document.addEventListener('input',e=>{const el=e.target;if(!isNum(el))return;"
    "const v=el.value,r=range(el);"
    "if(v.trim().startsWith('-')&&negZero(v)){e.stopImmediatePropagation();return;}"
    "if(r&&ok(v)&&(Number(v)<r[0]||Number(v)>r[1])){el.dataset.mmOut='1';"
    "e.stopImmediatePropagation();return;}"
    "el.dataset.mmOut='';if(ok(v))el.dataset.mmLast=v;},true);"
    "document.addEventListener('focusout',e=>{if(isNum(e.target))commit(e.target);},true);"
    "document.addEventListener('keydown',e=>{if(isNum(e.target)&&e.key==='Enter')"
    "commit(e.target);},true);}"
)
"""The browser side (see the module docstring); single quotes only: it sits in an
HTML attribute."""

READ_ONLY_CSS = (
    ".mantine-Slider-root:has([data-disabled]) + .mantine-NumberInput-root input{"
    "pointer-events:none;cursor:not-allowed;opacity:0.6;"
    "background:var(--mantine-color-default-hover,#f1f3f5);"
    "color:var(--mantine-color-dimmed,#868e96);}"
)
"""A disabled slider's number box looks like the other disabled inputs and takes no
clicks (the server ignores what a watcher types anyway)."""


def install(gui: viser.GuiApi) -> None:
    """Add the number-box script and style to a page (every browser, late ones too)."""
    gui.add_html(
        f"<style>{READ_ONLY_CSS}</style>"
        f'<img src="data:," alt="" style="display:none" onerror="{NUMBER_BOX_JS}">',
        order=1e6,
    )
