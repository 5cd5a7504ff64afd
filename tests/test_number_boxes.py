"""mmteleop_app.number_boxes: the script and style are installed in a form that runs.
(What they do in the browser: test_page_browser.py.)"""

from __future__ import annotations

from typing import Any

from mmteleop_app.number_boxes import NUMBER_BOX_JS, READ_ONLY_CSS, install


class _Gui:
    def __init__(self) -> None:
        self.html: list[tuple[str, dict[str, Any]]] = []

    def add_html(self, content: str, **kwargs: Any) -> None:
        self.html.append((content, kwargs))


def test_the_script_sits_in_an_onerror_attribute_intact() -> None:
    gui = _Gui()
    install(gui)  # type: ignore[arg-type]
    ((content, kwargs),) = gui.html
    assert '"' not in NUMBER_BOX_JS  # it is quoted with " in the attribute
    assert f'onerror="{NUMBER_BOX_JS}"' in content and 'src="data:,"' in content
    assert f"<style>{READ_ONLY_CSS}</style>" in content
    assert kwargs["order"] > 1000  # after every control
    # Balanced braces and parentheses: a cut string would not run at all.
    for a, b in ("{}", "()", "[]"):
        assert NUMBER_BOX_JS.count(a) == NUMBER_BOX_JS.count(b), a
    assert NUMBER_BOX_JS.startswith("if(!window.mmteleopBoxes)")  # installs once
