"""Whole-graph code: the process launcher and its profiles, graph evaluation, live collection,
bag replay, the transport self-test, and the probes tests and benchmarks drive a graph with."""
