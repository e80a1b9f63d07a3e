"""Plant plug-ins of the Preisach comparison in docs/nmpc.md ("On a wire with return-point memory").

Each name is a ``make(sample_time)`` factory for ``sma-casadi bench --plant
experiments/plants/preisach.py:NAME`` (run from the repository's root):

* ``paper``, ``flexinol_381um``: the preset's wire with a Preisach hysteresis
  (:class:`sma_casadi.plants.PreisachPlant`, 4096 hysterons, ρ = 0);
* ``paper_rho05``, ``paper_rho09``: the same with the thresholds' correlation 0.5, 0.9;
* ``paper_low``, ``paper_high``, ``flexinol_381um_low``, ``flexinol_381um_high``:
  issue 15's structural mismatch on that wire — h0 ∓/±15 %, μ± ∓/±3 °C, σ± ×1.3,
  thermal expansion 1e-5 /K and a one-sample sensor delay (the full benchmark's).
"""

from __future__ import annotations

from sma_casadi.model import SMAModel
from sma_casadi.parameters import preset
from sma_casadi.plants import Delayed, ThermalExpansion, compose, layer, preisach_plant

#: Thermal expansion of the mismatched plants [1/K] (experiments/full_benchmark.py's).
EXPANSION = 1e-5


def mismatched(name: str, sign: float):
    """The Preisach wire of preset ``name`` with issue 15's structural mismatch.

    Parameters
    ----------
    name : str
        Preset.
    sign : float
        −1 for the low plant, +1 for the high one.

    Returns
    -------
    callable
        A picklable ``make(sample_time)``.
    """
    p = preset(name)
    q = p.replace(h0=p.h0 * (1 + 0.15 * sign), mu_plus=p.mu_plus + 3 * sign,
                  mu_minus=p.mu_minus + 3 * sign, sigma_plus=p.sigma_plus * 1.3,
                  sigma_minus=p.sigma_minus * 1.3)
    length = float(SMAModel.wire_length(SMAModel.unpack(q.to_vector())))
    return compose(preisach_plant(q),
                   layer(ThermalExpansion, coefficient=EXPANSION, length=length,
                         ambient=q.ambient_temperature),
                   layer(Delayed, samples=1))


paper = preisach_plant(preset("paper"))
flexinol_381um = preisach_plant(preset("flexinol_381um"))
paper_rho05 = preisach_plant(preset("paper"), correlation=0.5)
paper_rho09 = preisach_plant(preset("paper"), correlation=0.9)
paper_low, paper_high = mismatched("paper", -1.0), mismatched("paper", 1.0)
flexinol_381um_low = mismatched("flexinol_381um", -1.0)
flexinol_381um_high = mismatched("flexinol_381um", 1.0)
