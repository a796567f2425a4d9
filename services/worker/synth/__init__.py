"""Synthetic photographs of keys with exact truth: the accuracy benchmark's test cases.

``scene.synthesize(blank, seed, size)`` makes one photo (JPEG bytes), the annotations a person
would click on it and truth.json; ``metrics.max_curve_deviation`` scores a reconstruction
against it; ``cases.benchmark_cases`` is the benchmark's case list.
"""
