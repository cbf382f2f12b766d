"""Control profiles for ``granrom client drive``: the one loader of :mod:`granrom.core.profiles`
(the same file format as ``granrom simulate --profile`` and ``granrom bench rom --profile``;
docs/profiles.md), re-exported here for the clients."""
from __future__ import annotations

from granrom.core.profiles import (ALIASES, BUILTIN, INTERP, Profile, blade_standard, default_profile,  # noqa: F401
                                   load_profile, pile_fill_discharge, profile_by_name, read_csv, read_json,
                                   read_profile, write_profile)

__all__ = ["ALIASES", "BUILTIN", "INTERP", "Profile", "blade_standard", "default_profile", "load_profile",
           "pile_fill_discharge", "profile_by_name", "read_csv", "read_json", "read_profile", "write_profile"]
