"""Library code behind ``asvops bench``: synthetic inputs and timed runs that return their numbers (nothing
here prints; :mod:`asvops.cli.bench` reports them). :mod:`asvops.benchmarks.replay` times ``replay log --rerun``."""
