"""Small example scripts in the style of zenoh-python's examples; each has ``main(conf, ...)``.

Run them with ``python -m granrom.clients.examples.<name> --connect tcp/127.0.0.1:7447 ...``.
"""
