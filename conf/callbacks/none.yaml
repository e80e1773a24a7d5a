# No callbacks (tests, benchmarks).
