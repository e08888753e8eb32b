"""Python reference for the minav-noise benchmark: pink-uniform noise with the `colorednoise`
package (powerlaw_psd_gaussian) followed by the normal CDF (scipy.special.ndtr).

Two ways to use it, both timed:
- per-step: a process object as RL code uses it (like pink-noise-rl's ColoredNoiseProcess): one
  sequence of seq_len steps is drawn and mapped at a time, then each step returns one sample.
- bulk: whole sequences drawn and mapped, no per-step calls (the most favourable case for numpy).

Prints one JSON line per mode with steps per second (median of 7 runs).
"""
import argparse
import importlib.metadata
import json
import time

import colorednoise
import numpy as np
from scipy.special import ndtr


class PinkUniform:
    def __init__(self, dims, seq_len, rng):
        self.dims, self.seq_len, self.rng = dims, seq_len, rng
        self.idx = seq_len

    def _refill(self):
        x = colorednoise.powerlaw_psd_gaussian(1.0, (self.dims, self.seq_len), random_state=self.rng)
        self.buf = 2.0 * ndtr(x) - 1.0
        self.idx = 0

    def sample(self):
        if self.idx == self.seq_len:
            self._refill()
        out = self.buf[:, self.idx].astype(np.float32)
        self.idx += 1
        return out


def median_rate(fn, steps, reps=7):
    rates = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        rates.append(steps / (time.perf_counter() - t))
    rates.sort()
    return rates[len(rates) // 2], rates[0], rates[-1]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=1 << 18)
    p.add_argument("--seq-len", type=int, default=4096)
    p.add_argument("--dims", type=int, default=3)
    a = p.parse_args()
    rng = np.random.default_rng(1)

    proc = PinkUniform(a.dims, a.seq_len, rng)

    def per_step():
        for _ in range(a.steps):
            proc.sample()

    def bulk():
        for _ in range(a.steps // a.seq_len):
            x = colorednoise.powerlaw_psd_gaussian(1.0, (a.dims, a.seq_len), random_state=rng)
            (2.0 * ndtr(x) - 1.0).astype(np.float32)

    for mode, fn in [("per-step", per_step), ("bulk", bulk)]:
        fn()  # warm-up
        med, lo, hi = median_rate(fn, a.steps)
        print(json.dumps({"impl": "python-colorednoise", "mode": mode, "kind": "pink-uniform", "dims": a.dims,
                          "seq_len": a.seq_len, "steps": a.steps, "steps_per_s": round(med), "min": round(lo),
                          "max": round(hi), "colorednoise": importlib.metadata.version("colorednoise"),
                          "numpy": np.__version__}))


if __name__ == "__main__":
    main()
