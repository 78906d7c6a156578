"""The CAN layer: the DBC, J1939 addressing, transport reassembly and the log readers."""

#: Frames per chunk that readers aim for: big enough that numpy's per-call overhead
#: vanishes, small enough that a chunk of (n, 8) data and its parse buffers stay at a few
#: MB and that the decode and writer threads overlap from the first chunk to the last
#: (measured on a 1M-frame candump decode: 65536 beats 32768, 49152, 98304 and 131072
#: by 2-10 %; on BLF it ties with 131072).  Here, not in :mod:`gtrac_id.can.frames`, so
#: that the decode options (and the cache's look-up, which keys on them) import no numpy.
DEFAULT_CHUNK_FRAMES = 65_536
