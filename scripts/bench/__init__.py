"""Benchmarks, one module each, on the shared harness (``scripts.bench.harness``): each prints its
markdown tables and writes ``results/NAME.json`` (commit, machine, arguments, date, rows)."""
