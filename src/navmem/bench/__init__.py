"""Benchmarks behind `navmem bench`: they print JSON figures and are never run by the tests."""
