"""The package's command lines, one module each, each with ``main(argv=None) -> int``
(the exit status): ``stlcbf-evaluate``, ``stlcbf-train``, ``stlcbf-soak`` and
``stlcbf-bench`` once installed, and ``python -m stlcbf_gym <command>``."""
