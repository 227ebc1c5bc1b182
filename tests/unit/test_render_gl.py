"""services.tools.render.gl: the OpenGL backend is chosen before mujoco is imported, EGL first."""

from __future__ import annotations

import subprocess
import sys

import pytest

from services.tools.render import gl


def test_the_command_imports_no_mujoco_before_it_has_chosen_the_backend() -> None:
    # MuJoCo fixes its backend when first imported: the command's own modules must not import it.
    modules = ", ".join(f"services.tools.render{m}" for m in ("", ".cli", ".timeline", ".gl"))
    code = f"import sys, {modules}; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_with_no_backend_set_it_chooses_egl_and_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(gl.ENV, raising=False)
    assert gl.choose() == ("egl", True)
    assert gl.os.environ[gl.ENV] == "egl"


@pytest.mark.parametrize("given", ["egl", "OSMesa "])
def test_a_backend_the_user_set_is_kept(monkeypatch: pytest.MonkeyPatch, given: str) -> None:
    monkeypatch.setenv(gl.ENV, given)
    assert gl.choose() == (given.strip().lower(), False)


@pytest.mark.parametrize("given", ["glfw", "bogus"])
def test_a_backend_that_renders_no_offscreen_pictures_is_refused(
    monkeypatch: pytest.MonkeyPatch, given: str
) -> None:
    monkeypatch.setenv(gl.ENV, given)
    with pytest.raises(gl.NoRenderer, match=given):
        gl.choose()


def test_when_osmesa_fails_after_egl_the_error_names_both(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(gl.EGL_ERROR_ENV, "ImportError: no EGL device")
    err = gl.fall_back("osmesa", False, RuntimeError("no OSMesa library\nsecond line"))
    text = str(err)
    assert "egl: ImportError: no EGL device" in text
    assert "osmesa: RuntimeError: no OSMesa library" in text and "second line" not in text


def test_a_backend_the_user_chose_is_not_replaced_when_it_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(gl.EGL_ERROR_ENV, raising=False)
    err = gl.fall_back("egl", False, RuntimeError("no display"))  # returns: no re-run on OSMesa
    assert "egl: RuntimeError: no display" in str(err)
