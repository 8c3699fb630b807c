"""How the shipped experts and demonstrations were made: TRPO training (:mod:`.train`), export of an SB3 model to
the shipped pickle-free format (:mod:`.export`) and the demonstration generator (:mod:`.make_demos`).

These need sb3-contrib (``pip install -e ".[benchmarks]"``); the library itself only loads the shipped files.
"""
