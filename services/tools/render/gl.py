"""Which OpenGL backend MuJoCo's offscreen renderer uses: EGL, else OSMesa.

MuJoCo picks its backend from ``MUJOCO_GL`` once, when ``mujoco`` is first
imported, and PyOpenGL binds its platform once too; so the choice is made
here before anything imports ``mujoco``, and falling back to OSMesa means
running the command again in a fresh process (:func:`fall_back`).
"""

from __future__ import annotations

import os
import sys

from common.errors import ClipFixError

ENV = "MUJOCO_GL"
# Set by the first attempt when EGL failed: its error, for the message if OSMesa fails as well.
EGL_ERROR_ENV = "CLIPFIX_RENDER_EGL_ERROR"
BACKENDS = ("egl", "osmesa")


class NoRenderer(ClipFixError, RuntimeError):
    """No OpenGL backend could make an offscreen context on this machine."""


def choose() -> tuple[str, bool]:
    """Set ``MUJOCO_GL`` for this process; returns the backend and whether it was chosen here.

    A backend the user set is kept (``egl`` or ``osmesa``); with none set, EGL.

    Raises:
        NoRenderer: ``MUJOCO_GL`` names a backend that renders no offscreen pictures here.
    """
    given = os.environ.get(ENV, "").strip().lower()
    if given:
        if given not in BACKENDS:
            raise NoRenderer(f"{ENV}={given!r} is not an offscreen backend: use one of {list(BACKENDS)}")
        return given, False
    os.environ[ENV] = BACKENDS[0]
    return BACKENDS[0], True


def fall_back(backend: str, chosen_here: bool, error: Exception) -> NoRenderer:
    """After ``backend`` failed: run this command again on OSMesa, or say why nothing renders.

    Replaces this process (``os.execve``) when EGL, chosen here, failed;
    otherwise returns the error to report.
    """
    if backend == "egl" and chosen_here:
        env = dict(os.environ, **{ENV: "osmesa", EGL_ERROR_ENV: _one_line(error)})
        env.pop("PYOPENGL_PLATFORM", None)  # set to egl by mujoco's EGL backend; OSMesa sets its own
        sys.stdout.flush()
        sys.stderr.flush()
        main = sys.modules.get("__main__")
        spec = getattr(main, "__spec__", None)  # set when run as ``python -m``
        again = ["-m", spec.name] if spec is not None else [sys.argv[0]]
        os.execve(sys.executable, [sys.executable, *again, *sys.argv[1:]], env)
    egl = os.environ.get(EGL_ERROR_ENV)
    tried = f"egl: {egl}; {backend}: {_one_line(error)}" if egl else f"{backend}: {_one_line(error)}"
    return NoRenderer(
        f"no OpenGL backend can render offscreen here ({tried}); install Mesa's EGL "
        "(Debian: libegl1 libgl1-mesa-dri) or OSMesa (libosmesa6)"
    )


def _one_line(error: Exception) -> str:
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}"
