"""The experiment platform: episode sweeps (process pools, Ray, a result cache), the evaluation
harness, the paper's studies and the figures built from them."""
