"""The 60 Hz loop: the thread with absolute deadlines (:mod:`.loop`), its knobs (:mod:`.config`),
input validation and latest-value state (:mod:`.inputs`), the network interface it drains and
publishes to (:mod:`.io`; the zenoh implementation :mod:`.bridge`), timing windows
(:mod:`.stats`) and real-time scheduling of the thread (:mod:`.realtime`).

    from granrom.server.loop import Loop, LoopConfig
"""
from granrom.server.loop.config import LoopConfig
from granrom.server.loop.loop import Loop

__all__ = ["Loop", "LoopConfig"]
