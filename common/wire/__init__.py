"""The wire: what crosses a process boundary, apart from the bus that carries it.

- ``vocabulary``: the cell's shared words as StrEnums, spelled as on the wire;
- ``keys``: every zenoh key expression, from one cell namespace;
- ``messages``: the msgpack message kinds and their schema engine;
- ``record``: the ``.cfxrec`` record format; ``record_mcap``: the MCAP one;
- ``records``: either format opened by its first bytes;
- ``foxglove``: Foxglove's 3D message schemas for the MCAP view topics.
"""
