"""The probe's point-spread function, from pymust's field simulator (a port of MUST / SIMUS).

Axially: the two-way pulse of the probe's transducer (``pymust.getpulse``), demodulated to
baseband. Laterally, per depth: the transmit field of a subaperture focused at the probe's
focal depth times the receive field focused dynamically at that depth (an expanding aperture at
a constant f-number, as scanners beamform), both from ``pymust.pfield``. The result is cached
per probe setting: a sweep computes it once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import hilbert

SOUND_MPS = 1540.0
PROBE = "L12-3v"  # a 192-element, 0.2 mm pitch, 7.5 MHz linear array like the paper's 12L3
TX_ELEMENTS = 64
RX_F_NUMBER = 2.0
BANDS = 12  # depths at which the lateral profile is computed; linear in between


@dataclass(frozen=True)
class PSF:
    """A baseband PSF: ``axial`` complex taps at ``dz`` mm (centred), and per band depth
    ``depths`` (mm) the lateral amplitude profiles ``lateral`` (bands, taps) at ``dx`` mm."""

    axial: np.ndarray
    depths: np.ndarray
    lateral: np.ndarray
    dz: float
    dx: float


def _param(frequency_mhz: float, elements: int):
    import pymust

    p = pymust.getparam(PROBE)
    p.fc = frequency_mhz * 1e6
    p.Nelements = elements
    p.c = SOUND_MPS
    return p


@lru_cache(maxsize=16)
def psf(frequency_mhz: float, focus_mm: float, depth_mm: float, dz: float, dx: float) -> PSF:
    """The PSF of the probe at ``frequency_mhz`` with its transmit focus at ``focus_mm``."""
    import pymust

    param = _param(frequency_mhz, TX_ELEMENTS)
    pulse, t = pymust.getpulse(param, 2)
    analytic = hilbert(pulse) * np.exp(-2j * np.pi * param.fc * t)
    z_pulse = t * SOUND_MPS / 2 * 1e3  # two-way time to depth, mm
    z_pulse -= z_pulse[np.argmax(np.abs(analytic))]
    half = int(np.ceil(max(abs(z_pulse[0]), abs(z_pulse[-1])) / dz))
    taps = np.arange(-half, half + 1) * dz
    axial = np.interp(taps, z_pulse, analytic.real, 0, 0) + 1j * np.interp(
        taps, z_pulse, analytic.imag, 0, 0
    )
    axial /= np.sqrt((np.abs(axial) ** 2).sum())

    depths = np.linspace(2.0, depth_mm, BANDS)
    reach = 4.0  # mm either side: the main lobe and first side lobes
    n = round(reach / dx)
    x = np.arange(-n, n + 1) * dx
    tx = _field(param, focus_mm, x, depths)
    lateral = np.empty((BANDS, len(x)))
    pitch_mm = param.pitch * 1e3
    for i, z in enumerate(depths):
        elements = int(np.clip(round(z / RX_F_NUMBER / pitch_mm), 8, 128))
        rx = _field(_param(frequency_mhz, elements), z, x, np.array([z]))[0]
        lateral[i] = tx[i] * rx
    lateral /= np.sqrt((lateral**2).sum(axis=1, keepdims=True))
    return PSF(axial.astype(np.complex64), depths, lateral.astype(np.float32), dz, dx)


def _field(param, focus_mm: float, x_mm: np.ndarray, z_mm: np.ndarray) -> np.ndarray:
    """RMS pressure (len(z), len(x)) of the aperture focused at ``focus_mm`` on the axis."""
    import pymust

    delays = pymust.txdelay(0.0, focus_mm * 1e-3, param)
    xx, zz = np.meshgrid(x_mm * 1e-3, z_mm * 1e-3)
    field = pymust.pfield(xx, 0 * xx, zz, delays, param)[0]
    return np.asarray(field, float).reshape(len(z_mm), len(x_mm))
