"""Record what a Python NMPC controller saw and did in a closed loop, to replay it in C."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["NMPCReplay", "record_nmpc_run"]


@dataclass
class NMPCReplay:
    """What a Python NMPC controller saw and did in a closed loop, for a C replay.

    Attributes
    ----------
    samples : list of dict
        The measurement dicts given to ``step``.
    previews : list of ndarray
        The per-sample reference previews given to ``step``.
    measurements : ndarray, shape (n, 2)
        ``[position_mm, temperature_C]`` per sample (the C harness's input).
    nodes : ndarray, shape (n, N + 1)
        The node references the controller derived (``NMPC.node_reference``).
    voltages : ndarray
        The controller's voltages.
    failures : int
        Its fallbacks.
    """

    samples: list
    previews: list
    measurements: np.ndarray
    nodes: np.ndarray
    voltages: np.ndarray
    failures: int


def record_nmpc_run(controller, params, reference, duration: float) -> NMPCReplay:
    """Run an ``NMPCController`` on the plant (:func:`~sma_casadi.closedloop.run_closed_loop`)
    and record its inputs and voltages.

    Parameters
    ----------
    controller : mpc.nmpc.NMPCController
    params : Parameters
        The plant.
    reference : callable
        E.g. :class:`~sma_casadi.reference.Sine`.
    duration : float
        [s].

    Returns
    -------
    NMPCReplay
    """
    from sma_casadi.closedloop import ClosedLoopSettings, run_closed_loop

    samples, previews, nodes, voltages = [], [], [], []

    class _Recording:
        name = controller.name
        preview_length = controller.preview_length

        @property
        def failures(self):
            return controller.failures

        def reset(self, sample, time=0.0):
            controller.reset(sample, time)

        def step(self, time, sample, preview):
            voltage = controller.step(time, sample, preview)
            samples.append(dict(sample))
            previews.append(np.array(preview, dtype=float))
            nodes.append(controller.problem.node_reference(preview))
            voltages.append(voltage)
            return voltage

    run_closed_loop(_Recording(), params, reference, ClosedLoopSettings(
        sample_time=controller.problem.limits.sample_time, duration=duration))
    measurements = np.array([[s["position_mm"], s["temperature_C"]] for s in samples])
    return NMPCReplay(samples, previews, measurements, np.array(nodes), np.array(voltages),
                      controller.failures)
