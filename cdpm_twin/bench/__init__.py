"""The benchmarks (`cdpm-twin bench`): `suite` (the rows of doc/benchmarks.md), the
arithmetic costs, the distributed sweep and the bare relay chain.
"""
