"""Command-line commands contributed by granrom.clients (registered via entry points).

Declared lazily (path, module, help) like :mod:`granrom.core.commands`; the module's
``register(tree)`` adds the arguments and handlers when one of its commands runs.
"""
from __future__ import annotations

MODULE = "granrom.clients.client_commands"

GROUPS: tuple[tuple[tuple[str, ...], str], ...] = (
    (("client",), "HIL/operator clients of a running service (zenoh)"),
    (("models",), "the service's model registry over REST"),
)

COMMANDS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    (("client", "drive"), MODULE, "play a control profile against the service, record, summarise"),
    (("client", "sensor"), MODULE, "publish height maps (range sensor) from a recorded run or a synthetic pile"),
    (("client", "plot"), MODULE, "render a recording to PNG (and MP4 with ffmpeg)"),
    (("models", "list"), MODULE, "stored models (* = active)"),
    (("models", "show"), MODULE, "one model's metadata"),
    (("models", "upload"), MODULE, "upload a model file (validated by the service)"),
    (("models", "activate"), MODULE, "swap a stored model in at the next tick"),
    (("models", "delete"), MODULE, "delete a stored model (not the active one)"),
)


def register(tree) -> None:
    tree.declare(GROUPS, COMMANDS)
