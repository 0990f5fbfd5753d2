"""Benchmarks (`make bench`, `python -m benchmarks.run [--quick] [--only NAME]`): each `bench_*.py`
measures one thing beside a reference measured in the same run and prints its figures; speed
and memory targets live here, never in timed unit tests."""
