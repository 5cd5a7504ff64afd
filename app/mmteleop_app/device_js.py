"""The browser side of the page's devices: a script that reads the gamepad and keys.

Standard web APIs only: ``navigator.getGamepads()`` (the W3C Gamepad API; gamepads with
``mapping == "standard"``), ``keydown`` / ``keyup`` (``KeyboardEvent.code``), and
``visibilitychange``. The page runs no ``<script>`` (viser renders HTML with
``innerHTML``): like :mod:`mmteleop_app.number_boxes`, the script is the ``onerror``
handler of an image that cannot load (whose scope is the image's, then the
document's: hence ``window.addEventListener``).

Every 10 ms the script reads the devices; it writes the state (the JSON of
:mod:`mmteleop.runtime.device_state`) into the page's hidden *device channel* — a viser
text input in a floating panel of its own, hidden by CSS, so that its messages go through
viser's normal GUI path but never share a throttle with the control panel's inputs
(viser sends only the newest GUI message of each 50-ms window per panel: a device
streaming through the control panel would drop a click or a slider's last value; a
3-D GUI container would do too, but viser 1.1.1 fails to render one) — at most every 60 ms,
and only while something is held or has just changed: an idle device sends nothing.
A hidden tab sends ``"h": 1`` once, at once (the server's dead-man), and its keys are
dropped (a hidden tab gets no ``keyup``); so does a lost focus (``blur``).
The phone page's controls (:mod:`mmteleop_app.phone_js`, ``window.mmteleopPhone``) go
into the same message (``"p"``), sent like a gamepad's while its dead-man is held.

A 3Dconnexion SpaceMouse is read through the Gamepad API too (no driver, no permission
prompt; WebHID would need one per device): the first connected pad that is *not*
standard-mapped, has at least six axes and whose id names 3Dconnexion (vendor ``256f``,
or ``046d`` with a ``c6xx`` product, or "3Dconnexion" / "SpaceMouse" / "SpaceNavigator"
/ ...: :data:`SPACE_ID`) is sent as ``"s"`` (its first six axes, its buttons), next to a
standard gamepad's ``"g"``: both may be plugged in at once.

With ``episodes`` (``serve --collect``) the script also counts the presses of the
episode actions (:data:`~mmteleop.runtime.input_map.EPISODE_KEYS` with Shift,
:data:`~mmteleop.runtime.input_map.EPISODE_BUTTONS` with Back held: each rising edge of
a 10-ms read) and sends the counts (``"e"``): a press is never lost between two
messages, and one message per press is enough (the server acts on a count that grew).
"""

from __future__ import annotations

import json
from collections.abc import Sequence

from mmteleop.runtime.input_map import EPISODE_BUTTONS, EPISODE_HOLD, EPISODE_KEYS

PERIOD_MS = 60
"""Shortest time between two messages of a device script [ms]: just over viser's own GUI
throttle (50 ms), so that viser never holds a message back for the rest of its window."""
POLL_MS = 10
"""How often the script reads the devices [ms]."""
SPACE_ID = (r"3dconnexion|space ?(mouse|navigator|explorer|pilot|traveller|ball)|"
            r"cadman|vendor: ?256f|256f-|vendor: ?046d product: ?c6|046d-c6")
"""A JavaScript regular expression (case-insensitive) matched against a non-standard
gamepad's id: a SpaceMouse's name or vendor (Chromium's ids read "3Dconnexion
SpaceMouse Compact (Vendor: 256f Product: c635)" on Linux and Windows, "256f-c635-..."
on macOS)."""


def _quoted(value: object) -> str:
    return json.dumps(value).replace('"', "'")


def device_js(channel_uuid: str, keys: Sequence[str], episodes: bool = False) -> str:
    """The script for the channel ``channel_uuid``, watching the mapped ``keys`` (and,
    with ``episodes``, the episode actions' keys and buttons; single quotes only: it
    sits in an HTML attribute)."""
    key_list = _quoted(sorted(set(keys)))
    ep_keys = _quoted({k: i for i, k in enumerate(EPISODE_KEYS)} if episodes else {})
    ep_pad = _quoted([int(b[1:]) for b in EPISODE_BUTTONS] if episodes else [])
    return (
        "if(!window.mmteleopDevices){window.mmteleopDevices=1;"
        f"const UUID='{channel_uuid}',KEYS=new Set({key_list}),PERIOD={PERIOD_MS};"
        f"const EK={ep_keys},EB={ep_pad},HOLD={int(EPISODE_HOLD[1:])};"
        "const st={k:new Set(),last:'',at:0,n:0,e:EB.map(()=>0),eb:EB.map(()=>false)};"
        "const btn=(p,i)=>!!(p&&p.buttons[i]&&p.buttons[i].value>=0.5);"
        "const box=()=>{for(const l of document.querySelectorAll('label')){"
        "if(l.htmlFor===UUID){const r=l.closest('.mantine-Flex-root');"
        "return r&&r.querySelector('input');}}return null;};"
        "const field=t=>t&&(t.tagName==='INPUT'||t.tagName==='TEXTAREA'||"
        "t.tagName==='SELECT'||t.isContentEditable);"
        "window.addEventListener('keydown',e=>{if(field(e.target))return;"
        "if(KEYS.has(e.code)){st.k.add(e.code);tick(1);}"
        "if(e.code in EK&&e.shiftKey&&!e.ctrlKey&&!e.altKey&&!e.metaKey&&!e.repeat){"
        "st.e[EK[e.code]]++;tick(1);}},true);"
        "window.addEventListener('keyup',e=>{if(st.k.delete(e.code))tick(1);},true);"
        "window.addEventListener('blur',()=>{st.k.clear();tick(1);});"
        "document.addEventListener('visibilitychange',()=>{st.k.clear();tick(2);});"
        "window.addEventListener('gamepaddisconnected',()=>tick(1));"
        "const pad=()=>{const ps=navigator.getGamepads?navigator.getGamepads():[];"
        "for(const p of ps||[]){if(p&&p.connected&&p.mapping==='standard')return p;}"
        "return null;};"
        f"const SPACE=/{SPACE_ID}/i;"
        "const space=()=>{const ps=navigator.getGamepads?navigator.getGamepads():[];"
        "for(const p of ps||[]){if(p&&p.connected&&p.mapping!=='standard'&&"
        "p.axes.length>=6&&SPACE.test(String(p.id)))return p;}return null;};"
        "const r3=x=>Math.round(x*1000)/1000;"
        "const tick=force=>{const el=box();if(!el)return;const h=document.hidden?1:0;"
        "const p=h?null:pad();"
        "EB.forEach((b,i)=>{const on=btn(p,HOLD)&&btn(p,b);if(on&&!st.eb[i])st.e[i]++;"
        "st.eb[i]=on;});"
        "const g=p?{id:String(p.id).slice(0,60),ax:Array.from(p.axes).slice(0,16).map(r3),"
        "bt:Array.from(p.buttons).slice(0,32).map(b=>r3(b.value))}:null;"
        "const k=h?[]:Array.from(st.k);"
        "const q=h?null:space();"
        "const s=q?{id:String(q.id).slice(0,60),ax:Array.from(q.axes).slice(0,6).map(r3),"
        "bt:Array.from(q.buttons).slice(0,8).map(b=>r3(b.value))}:null;"
        "const act=d=>!!d&&(d.ax.some(x=>Math.abs(x)>0.05)||d.bt.some(x=>x>0.05));"
        "const P=window.mmteleopPhone?window.mmteleopPhone():undefined;"
        "const body=JSON.stringify({g:g,s:s,k:k,h:h,e:st.e,p:P});"
        "const busy=k.length>0||act(g)||act(s)||!!(P&&P.d);"
        "const now=performance.now();"
        "if(body===st.last&&!busy)return;"
        "if(force!==2&&now-st.at<PERIOD)return;"
        "st.last=body;st.at=now;st.n++;"
        "const msg=JSON.stringify({g:g,s:s,k:k,h:h,e:st.e,p:P,t:Date.now(),n:st.n});"
        "Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,'value').set.call(el,msg);"
        "el.dispatchEvent(new Event('input',{bubbles:true}));};"
        f"window.mmteleopTick=tick;setInterval(()=>tick(0),{POLL_MS});}}"
    )
