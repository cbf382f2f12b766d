"""Benchmarks of the service: the loop at 60 Hz with zenoh latency (:mod:`.loop`), whether the
machine can hold 60 Hz (:mod:`.stalls`, kernel in :mod:`.kernels`), and reliability against a real
``granrom serve`` (:mod:`.reliability`: zenoh inputs, REST, faults, load). Commands in
:mod:`.commands`. Test tooling: these use the clients' zenoh client; the service never does."""
