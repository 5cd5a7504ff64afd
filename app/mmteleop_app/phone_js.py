"""The phone page: the same page opened as ``/?phone=1`` turns a phone into the master.

Its script (like :mod:`mmteleop_app.device_js`'s, the ``onerror`` handler of an image
that cannot load; single quotes only) does nothing unless the page's address has a
``phone`` query. Then it lays a full-screen phone UI over the page (the top of the 3-D
view stays visible between a status bar and the pads) and hands its state to the device
script (``window.mmteleopPhone``), which sends it through the page's one device channel
as ``"p"`` (:class:`~mmteleop.runtime.device_state.PhoneState`):

* **HOLD TO DRIVE** — the dead-man: driving while a finger is on it; lifted, cancelled,
  the tab hidden or the page left (``pagehide``), it is released;
* **the pad** — a virtual stick: the finger's offset from where it touched down, as a
  fraction of a third of the pad's size, right and forward (the view's, on the floor);
* **the strip** (right) — the same, up and down;
* **the ε slider** (top) — absolute: where the finger is along it, 0 left, 1 right (sent
  once touched: a press does not jump ε to a value the operator never chose);
* **the phone's attitude** — ``deviceorientation`` (alpha, beta, gamma), sent while
  the dead-man is held; the server maps it absolute-relative to the press
  (:mod:`mmteleop.runtime.attitude`). Where ``DeviceOrientationEvent.requestPermission``
  exists (iOS Safari; Chromium 156 has it too) it is asked on a user gesture: a click of
  *Enable tilt* (what iOS needs: a touch's ``pointerdown`` is no user activation there),
  or the first press of the dead-man (enough for Chromium). Outside a secure context
  (https or localhost) browsers send no orientation: the bar says so and the pads still
  work.

Pointer events (``pointerId`` per control, captured) let two thumbs work at once: one on
the dead-man, one on the pad, the strip or the slider. *Controls* hides the pads (and
releases the dead-man) to reach the page's own panel (*Take control*, the token).
"""

from __future__ import annotations

PHONE_QUERY = "phone"
"""The query parameter that makes the page a phone's (``/?phone=1``)."""


_LAYOUT = (
    # The overlay: a status bar (with Enable tilt and Controls), the 3-D view between,
    # the pads at the bottom (ε slider across the top; dead-man, pad, strip).
    "const mk=(css,text,id)=>{const d=document.createElement('div');d.style.cssText=css;"
    "if(text)d.textContent=text;if(id)d.id=id;return d;};"
    "const ui=mk('position:fixed;inset:0;z-index:190;display:flex;flex-direction:column;"
    "pointer-events:none;font:15px system-ui,sans-serif;color:#fff;user-select:none;"
    "-webkit-user-select:none','','mmteleop-phone');"
    "const bar=mk('pointer-events:auto;display:flex;gap:6px;align-items:center;"
    "padding:6px;background:rgba(20,20,30,.85)');"
    "const msg=mk('flex:1;font-size:13px','Hold DRIVE; the pad moves, tilting turns.',"
    "'mmteleop-phone-msg');"
    "const btn=(t,id)=>{const b=document.createElement('button');b.textContent=t;b.id=id;"
    "b.style.cssText='padding:8px 10px;border-radius:8px;border:0;background:#1f77b4;"
    "color:#fff;font:inherit';return b;};"
    "const perm=btn('Enable tilt','mmteleop-phone-perm'),"
    "more=btn('Controls','mmteleop-phone-panel');"
    "bar.append(msg,perm,more);"
    "const pads=mk('pointer-events:auto;display:grid;grid-template-columns:32% 1fr 20%;"
    "grid-template-rows:56px 1fr;gap:8px;padding:8px;height:55%;margin-top:auto;"
    "background:rgba(20,20,30,.6);touch-action:none','','mmteleop-phone-pads');"
    "const eps=mk('grid-column:1/4;position:relative;border-radius:10px;"
    "background:#333;touch-action:none','','mmteleop-phone-eps');"
    "const fill=mk('position:absolute;left:0;top:0;bottom:0;width:0;border-radius:10px;"
    "background:#9467bd');"
    "const epsTxt=mk('position:absolute;inset:0;display:flex;align-items:center;"
    "justify-content:center','ε: slide (0 platform … 1 arm)');"
    "eps.append(fill,epsTxt);"
    "const box='border-radius:14px;display:flex;align-items:center;"
    "justify-content:center;text-align:center;touch-action:none;';"
    "const dead=mk(box+'background:#555;font-weight:700;font-size:19px',"
    "'HOLD TO DRIVE','mmteleop-phone-deadman');"
    "const pad=mk(box+'background:#2a2a3a','move: drag (the floor, as you look)',"
    "'mmteleop-phone-pad');"
    "const strip=mk(box+'background:#2a3a2a','up / down','mmteleop-phone-strip');"
    "pads.append(eps,dead,pad,strip);ui.append(bar,pads);document.body.append(ui);"
)


def phone_js() -> str:
    """The phone page's script (single quotes only: it sits in an HTML attribute)."""
    return (
        "if(!window.mmteleopPhoneUI&&"
        f"new URLSearchParams(location.search).has('{PHONE_QUERY}')){{"
        "window.mmteleopPhoneUI=1;"
        "const ph={d:0,o:null,v:[0,0,0],e:null};"
        "window.mmteleopPhone=()=>({d:ph.d,o:ph.d?ph.o:null,v:ph.d?ph.v.slice():[0,0,0],"
        "e:ph.e});"
        "const tick=f=>window.mmteleopTick&&window.mmteleopTick(f||1);"
        "const r3=x=>Math.round(x*1000)/1000;"
        + _LAYOUT
        # One pointer per control, captured: two thumbs at once.
        + "const own=(el,down,move,up)=>{let id=null;"
        "el.addEventListener('pointerdown',e=>{if(id!==null)return;id=e.pointerId;"
        "try{el.setPointerCapture(id);}catch(_){}down(e);e.preventDefault();});"
        "el.addEventListener('pointermove',e=>{if(e.pointerId===id){move(e);"
        "e.preventDefault();}});"
        "const end=e=>{if(e.pointerId===id){id=null;up();}};"
        "['pointerup','pointercancel','lostpointercapture'].forEach("
        "n=>el.addEventListener(n,end));};"
        "const stick=(el,set)=>{let x0=0,y0=0;"
        "const R=()=>Math.max(30,Math.min(el.clientWidth,el.clientHeight)/3);"
        "own(el,e=>{x0=e.clientX;y0=e.clientY;el.style.outline='3px solid #ff7f0e';},"
        "e=>{const r=R(),c=v=>r3(Math.max(-1,Math.min(1,v/r)));"
        "set(c(e.clientX-x0),c(y0-e.clientY));tick();},"
        "()=>{set(0,0);el.style.outline='';tick();});};"
        "stick(pad,(x,y)=>{ph.v[0]=x;ph.v[1]=y;});"
        "stick(strip,(x,y)=>{ph.v[2]=y;});"
        "const setE=e=>{const r=eps.getBoundingClientRect();"
        "ph.e=r3(Math.max(0,Math.min(1,(e.clientX-r.left)/Math.max(1,r.width))));"
        "fill.style.width=(100*ph.e)+'%';epsTxt.textContent='ε '+ph.e.toFixed(2);tick();};"
        "own(eps,setE,setE,()=>{});"
        "const release=()=>{ph.d=0;dead.style.background='#555';"
        "dead.textContent='HOLD TO DRIVE';tick(2);};"
        "let listening=false;const listen=()=>{if(listening)return;listening=true;"
        "window.addEventListener('deviceorientation',e=>{"
        "if(e.alpha===null&&e.beta===null&&e.gamma===null)return;"
        "ph.o=[r3(e.alpha||0),r3(e.beta||0),r3(e.gamma||0)];if(ph.d)tick();});};"
        "const D=window.DeviceOrientationEvent;"
        "const asks=!!(D&&typeof D.requestPermission==='function');"
        "const ask=()=>{if(!window.isSecureContext){msg.textContent='Not a secure "
        "context (https or localhost): no tilt, the pads work. See docs/devices.md.';"
        "return;}if(!asks){listen();return;}"
        "D.requestPermission().then(r=>{if(r==='granted'){listen();perm.style.display="
        "'none';}else msg.textContent='Tilt refused: the pads still work.';})"
        ".catch(()=>{msg.textContent='Tap Enable tilt to allow the motion sensors.';});};"
        "if(!asks){perm.style.display='none';ask();}"
        "perm.addEventListener('click',ask);"
        "own(dead,()=>{if(asks&&!listening)ask();ph.d=1;dead.style.background='#2ca02c';"
        "dead.textContent='DRIVING';tick(2);},()=>{},release);"
        "more.addEventListener('click',()=>{const hide=pads.style.display!=='none';"
        "pads.style.display=hide?'none':'grid';more.textContent=hide?'Phone pads':"
        "'Controls';if(hide)release();});"
        "document.addEventListener('visibilitychange',()=>{if(document.hidden)release();});"
        "window.addEventListener('pagehide',release);"
        "}"
    )
