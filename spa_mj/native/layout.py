"""The per-run parameter array: one float64 array per run, and where everything sits in it.

:func:`spa_mj.native.pack` builds the array from the assembled Python
objects; :func:`spa_mj.native.install` completes the model-dependent part of
the header and copies the whole array into the run's ``d.userdata`` (MuJoCo's
per-``MjData`` user buffer, ``m.nuserdata`` doubles, set through
``MjSpec.nuserdata`` before compiling). The native callbacks read everything
from there, so several ``MjData`` (each with its own parameters) can be
stepped at once; nothing per run lives in a global.

Layout (indices into the array; integers are stored as exact doubles)::

    [0, HEADER)            header
        H_MAGIC     0      MAGIC once install() has completed the header, else 0
        H_LEN       1      total length of the array (doubles)
        H_NZ        2      controller state dimension n_z
        H_MOTOR     3      actuator id of ``motor``          (install)
        H_DIST      4      actuator id of ``disturbance``    (install)
        H_MODE      5      MODE_CONTINUOUS or MODE_SAMPLED   (install)
        H_ACTADR    6      act address of ``motor`` (continuous, n_z > 0; install)
        H_QL..H_VD  7..10  qpos/qvel addresses of x1 = θ2, x2 = θ2', x3 = θ1, x4 = θ1' (install)
        H_CTRL      11     start of the controller block
        H_NCTRL     12     its length
        H_DISTB     13     start of the disturbance block
        H_NDIST     14     its length
        H_ENC_CL    15     load encoder: counts / 2π (0: exact θ2; continuous mode only)
        H_ENC_QL    16     load encoder: 2π / counts, rad
        H_ENC_CD    17     drive encoder: counts / 2π (0: exact θ1; continuous mode only)
        H_ENC_QD    18     drive encoder: 2π / counts, rad
        H_CENTRY    19     address of the controller kernel's C entry (pack; this process only)
        H_DENTRY    20     address of the disturbance kernel's C entry (pack; this process only)
        21 .. 23           reserved (0)
    [HEADER, HEADER + SCRATCH)   scratch, written by the callbacks
        S_U         24     commanded u of the current stage (act_dyn -> act_bias), N m
        S_PEAK      25     running max |commanded u| over every stage evaluation, N m (NaN sticks)
        S_HELD      26     the held u of sampled mode, N m (written by the engine)
        S_NEVAL     27     number of controller evaluations (stages)
        S_NBAD      28     number of evaluations whose u or z' was not finite
        S_TBAD      29     stage time of the first such evaluation, s (NaN: none)
        30, 31             reserved (0)

The entry addresses are what the compiled callbacks call (they are the same
for every kernel, so the kernel choice is read from here); they are valid
in the process that packed the array only.

The encoder entries quantise the angles the controller kernel sees in
continuous mode, ``floor(θ c) q`` (:class:`spa_mj.model.sensors.Sensor`, the same
operations); the torque limit is not here: MuJoCo clips the motor's force
(its ``forcerange``), so the callbacks return the commanded torque.
    [CTRL_START, ...)      controller block (layout: the controller's pack function)
    [..., H_LEN)           disturbance block (layout: the disturbance's pack function)

The blocks of the shipped kinds are documented in :mod:`spa_mj.native.kernels`.
"""

from __future__ import annotations

import struct

__all__ = [
    "MAGIC",
    "HEADER",
    "SCRATCH",
    "CTRL_START",
    "MODE_CONTINUOUS",
    "MODE_SAMPLED",
]

#: The bit pattern of the bytes ``b"spa_mjN1"`` read as a little-endian double.
MAGIC = struct.unpack("<d", b"spa_mjN1")[0]

H_MAGIC = 0
H_LEN = 1
H_NZ = 2
H_MOTOR = 3
H_DIST = 4
H_MODE = 5
H_ACTADR = 6
H_QL = 7
H_VL = 8
H_QD = 9
H_VD = 10
H_CTRL = 11
H_NCTRL = 12
H_DISTB = 13
H_NDIST = 14
H_ENC_CL = 15
H_ENC_QL = 16
H_ENC_CD = 17
H_ENC_QD = 18
H_CENTRY = 19
H_DENTRY = 20
HEADER = 24

S_U = 24
S_PEAK = 25
S_HELD = 26
S_NEVAL = 27
S_NBAD = 28
S_TBAD = 29
SCRATCH = 8

#: Index where the controller block starts.
CTRL_START = HEADER + SCRATCH

MODE_CONTINUOUS = 0
MODE_SAMPLED = 1
