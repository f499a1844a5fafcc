"""A protocol-level viser client: connects to a live view like a browser does (subprotocol
viser-v<version>, one camera message so viser counts it as a client) and consumes its frames.

Used by the tests and by `python -m bench.viewcost` to measure what streaming costs the
simulation without a browser's own CPU use in the figure.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import msgspec.msgpack


def camera_message() -> bytes:
    from viser import _messages
    m = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 1.2, 2.5), fov=1.0, near=0.01,
                                      far=100.0, image_height=600, image_width=800, look_at=(0.0, 1.0, 0.0),
                                      up_direction=(0.0, 1.0, 0.0))
    return msgspec.msgpack.encode(m.as_serializable_dict())


@dataclass
class ViewStats:
    messages: int = 0
    bytes: int = 0
    glb_updates: int = 0  # messages that carry a GLB (the tension-coloured garment)
    seconds: float = 0.0
    first_glb_s: float | None = None
    closed: str | None = None
    samples: list = field(default_factory=list)


async def watch(url: str, seconds: float, *, read_delay_s: float = 0.0) -> ViewStats:
    """Connect to `url` (ws://host:port/view/<id>) for `seconds`; read_delay_s simulates a slow browser."""
    import viser
    from websockets.asyncio.client import connect

    st = ViewStats()
    t0 = time.perf_counter()
    async with connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, compression=None,
                       ping_interval=None) as ws:
        await ws.send(camera_message())
        try:
            while (left := seconds - (time.perf_counter() - t0)) > 0:
                try:
                    m = await asyncio.wait_for(ws.recv(), timeout=left)
                except asyncio.TimeoutError:
                    break
                st.messages += 1
                st.bytes += len(m)
                if b"glTF" in m:
                    st.glb_updates += 1
                    if st.first_glb_s is None:
                        st.first_glb_s = time.perf_counter() - t0
                if read_delay_s:
                    await asyncio.sleep(read_delay_s)
        except Exception as e:  # closed by the server
            st.closed = repr(e)
    st.seconds = time.perf_counter() - t0
    return st


def watch_sync(url: str, seconds: float, **kw) -> ViewStats:
    return asyncio.run(watch(url, seconds, **kw))
