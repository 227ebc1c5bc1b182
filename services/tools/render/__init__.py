"""clipfix-render: a recorded run drawn offscreen by MuJoCo's renderer, as a video or PNG frames.

``timeline`` reads the record into frames, ``gl`` picks the OpenGL backend,
``picture`` poses and draws the cell, ``sinks`` writes the pictures, ``cli``
is the command.
"""

from services.tools.render.cli import main

__all__ = ["main"]
