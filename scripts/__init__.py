"""The project's scripts: ``setup.sh`` and ``build_extension.py`` at the top, the benchmarks in
``bench/`` and the fitting of our small shipped models in ``models/``. Run the Python ones from
the repository root as modules: ``.venv/bin/python -m scripts.bench.reference``."""
