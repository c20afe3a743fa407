"""The zero-shot benchmark: suites and scoring (`benchmark`), results.json (`results`) and the
partner pools (`pool`, bundled in `pools/`). Imports `methods` and below."""
