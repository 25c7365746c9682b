"""CoACD helper process (see :class:`gafd.sim.coacd_runner.CoacdRunner`); run as a script.

Protocol on stdin / stdout: each message is an 8-byte little-endian length and a pickle. A
request is ``(vertices, faces, kwargs)``; the answer is ``("ok", [(vertices, faces), ...])`` or
``("error", message)``. It imports only numpy and coacd, so it starts fast and owns no threads of
the parent (the parent may hold OpenMP / embree state that a fork would copy).
"""

import pickle
import struct
import sys


def _read(stream, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = stream.read(n - len(buf))
        if not chunk:
            raise EOFError
        buf += chunk
    return buf


def main() -> None:
    import numpy as np
    import coacd

    coacd.set_log_level("error")
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            (n,) = struct.unpack("<Q", _read(inp, 8))
            vertices, faces, kwargs = pickle.loads(_read(inp, n))
        except EOFError:
            return
        try:
            res = coacd.run_coacd(coacd.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64)), **kwargs)
            msg = ("ok", [(np.asarray(v, np.float64), np.asarray(f)) for v, f in res])
        except Exception as e:  # noqa: BLE001 - reported to the parent
            msg = ("error", f"{type(e).__name__}: {e}")
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        out.write(struct.pack("<Q", len(data)) + data)
        out.flush()


if __name__ == "__main__":
    main()
