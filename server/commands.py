"""Command-line commands contributed by granrom.server (registered via entry points).

Declared lazily (path, module, help) like :mod:`granrom.core.commands`; each module's
``register(tree)`` adds its arguments and handler when its command runs.
"""
from __future__ import annotations

COMMANDS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    (("serve",), "granrom.server.serve", "run the real-time service (REST + zenoh + 60 Hz loop)"),
    (("warmup",), "granrom.server.warmup",
     "compile the service's kernels into numba's on-disk cache, so the first granrom serve starts in seconds"),
    (("bench", "loop"), "granrom.server.bench.commands",
     "loop tick time and jitter at 60 Hz, and zenoh control-to-output latency"),
    (("bench", "stalls"), "granrom.server.bench.commands",
     "can this machine hold 60 Hz? fixed work per tick, each slow tick classified (preempted, faulting, "
     "steal, blocked, cpu_slow)"),
    (("bench", "reliability"), "granrom.server.bench.commands",
     "bad input, faults and load against a real granrom serve"),
    (("zenoh", "router"), "granrom.server.router",
     "run a zenoh router (authentication, access control, TLS from a config file)"),
)


def register(tree) -> None:
    tree.declare((), COMMANDS)
