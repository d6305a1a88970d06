"""Benchmark the pipeline and the score: the synthetic generator, the experiment harnesses, the
regression gates, the ``panicle`` command and the speed benchmarks (``python -m bench.perf.<name>``).

The packages are imported on first use: :mod:`bench.synthetic`, :mod:`bench.experiments`,
:mod:`bench.gate`, :mod:`bench.cli`, :mod:`bench.perf`.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submodules=["cli", "experiments", "gate", "perf", "synthetic"],
    submod_attrs={
        "experiments": ["ablation_tables", "noise_run", "reconstruct_run", "validation"],
        "gate": ["CheckConfig", "compare_figures", "measure"],
        "synthetic": ["SynthConfig", "make_config", "synth_dataset"],
    },
)
