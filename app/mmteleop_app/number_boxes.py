"""How the pages' number boxes behave in the browser, where viser leaves gaps.

Measured in Chromium with viser 1.1.1 (issues 16 and 25). viser's number boxes (the
box of every slider, each field of a vector such as *Target [m]*) are Mantine
``NumberInput``s on react-number-format, and they send on every change
(``onChange`` → ``setValue``; a vector's empty field is sent as 0):

* clearing the ε box and typing "0.8" sent 0 on the way (the platform took all the
  work for a moment), and retyping a target field over another value sent x = 0 first;
* the formatter drops what is not a digit as it is typed: "1e9" became 19;
* "-0" is sent as -0 and shown back as "0": the minus was gone when the next digit
  came; letters left the box empty, and nothing is sent for an empty box, so the
  server could not answer it; a disabled slider left its number box editable.

The server still validates every value (clamps, rejects, the target's leash, pushes
the applied one back); what only the browser can do is here, installed once per page
by :func:`install`. A number box on these pages **commits, it does not stream**:

* what is typed stays in the box, untouched and unsent (the box's own ``input`` and
  ``change`` events are stopped before React sees them), until Enter or leaving the
  box; the spinner arrows (and the keyboard's arrow keys on a box not being edited)
  still step at once;
* on commit the text *as typed* is read (the server may have pushed a new value into
  the box meanwhile: a target that a device moves), as JavaScript reads a number, exponents included
  ("1e9", "2.5e-1"), clamped to the slider's range in a slider's box ("-0.2" gives 0),
  and handed to the box as a plain decimal, which sends it once;
* a commit with no number in the box (empty, "abc", "-") puts back the number the box
  showed before the edit, and sends nothing;
* the number box of a disabled slider looks disabled and takes no clicks.

This is not time-based (no debounce): nothing is sent until the operator says the
number is complete.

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
    "const range=el=>{const row=el.closest('.mantine-Flex-root');"
    "const t=row&&row.querySelector('[role=slider]');if(!t)return null;"
    "const lo=Number(t.getAttribute('aria-valuemin')),hi=Number(t.getAttribute('aria-valuemax'));"
    "return isFinite(lo)&&isFinite(hi)?[lo,hi]:null;};"
    "const fmt=x=>{if(Math.abs(x)<1e-12)return '0';x=Math.max(-1e15,Math.min(1e15,x));"
    "const s=x.toFixed(12);return s.replace(/0+$/,'').replace(/[.]$/,'');};"
    "const put=(el,v)=>{Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,"
    "'value').set.call(el,v);el.dispatchEvent(new Event('input',{bubbles:true}));};"
    "const commit=el=>{if(!el.dataset.mmDirty)return;el.dataset.mmDirty='';"
    "const t=el.dataset.mmText;delete el.dataset.mmText;"
    "const v=(t!==undefined?t:el.value).trim(),r=range(el);"
    "if(ok(v)){const x=Number(v);put(el,fmt(r?Math.min(r[1],Math.max(r[0],x)):x));return;}"
    "if(el.dataset.mmLast!==undefined)put(el,el.dataset.mmLast);};"
    "document.addEventListener('beforeinput',e=>{const el=e.target;"
    "if(isNum(el)&&!el.dataset.mmDirty)el.dataset.mmLast=el.value;},true);"
    "const hold=e=>{const el=e.target;if(!isNum(el)||!e.isTrusted)return;"
    "e.stopImmediatePropagation();"
    "if(e.type==='input'){el.dataset.mmDirty='1';el.dataset.mmText=el.value;}"
    "else commit(el);};"
    "document.addEventListener('input',hold,true);"
    "document.addEventListener('change',hold,true);"
    "document.addEventListener('focusout',e=>{if(isNum(e.target))commit(e.target);},true);"
    "document.addEventListener('pointerdown',e=>{const el=document.activeElement;"
    "if(isNum(el)&&e.target!==el)commit(el);},true);"
    "document.addEventListener('keydown',e=>{const el=e.target;if(!isNum(el)||!e.isTrusted)return;"
    "const step=e.key==='ArrowUp'||e.key==='ArrowDown';"
    "if(step&&!el.dataset.mmDirty)return;"
    "e.stopImmediatePropagation();"
    "if(step)e.preventDefault();"
    "if(step||e.key==='Enter'||e.key==='Tab')commit(el);},true);}"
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
