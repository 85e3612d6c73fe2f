"""Helpers the tests (and a few benchmarks) share: synthetic rigs, clips and checks."""
