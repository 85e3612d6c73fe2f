"""The body's mass distribution on the capture skeleton: de Leva's (1996) segment table (adjusted
Zatsiorsky-Seluyanov parameters, male), each segment's centre of mass placed on the 15 joints.

Every segment's centre is a fixed linear combination of joint positions, so the whole body's
centre of mass (CoM) is one weight vector over the joints: ``com = COM_WEIGHTS @ joints``. The
segments scale with the template's own joints, so the table fits any body; its total mass
cancels out of the CoM.
"""

from __future__ import annotations

import numpy as np

from .skeleton import JOINT_INDEX, NUM_JOINTS

#: segment -> (share of the body's mass, {joint: weight} of its centre of mass). Proximal-to-distal
#: CoM fractions are de Leva's; the head's centre (half-way down from the vertex) sits 0.85 of the
#: spine -> neck length above the neck on anny's bodies, the trunk's 44.86 % of the way from the
#: neck (cervicale) to the hips' midpoint; hands and feet, which the skeleton ends at, add their
#: mass near the wrist and ankle.
SEGMENTS: dict[str, tuple[float, dict[str, float]]] = {
    "head": (0.0694, {"neck": 1.85, "spine": -0.85}),
    "trunk": (0.4346, {"neck": 1 - 0.4486, "l_hip": 0.4486 / 2, "r_hip": 0.4486 / 2}),
    **{
        f"{side}_{name}": (share, {f"{side}_{a}": 1 - f, f"{side}_{b}": f})
        for side in ("l", "r")
        for name, share, a, b, f in (
            ("upper_arm", 0.0271, "shoulder", "elbow", 0.5772),
            ("forearm", 0.0162, "elbow", "wrist", 0.4574),
            ("hand", 0.0061, "elbow", "wrist", 1.25),  # a hand's centre lies beyond the wrist
            ("thigh", 0.1416, "hip", "knee", 0.4095),
            ("shank", 0.0433, "knee", "ankle", 0.4459),
            ("foot", 0.0137, "knee", "ankle", 1.0),
        )
    },
}


def _com_weights() -> np.ndarray:
    weights = np.zeros(NUM_JOINTS)
    for share, where in SEGMENTS.values():
        for joint, w in where.items():
            weights[JOINT_INDEX[joint]] += share * w
    return weights / weights.sum()


#: (15,) the whole body's centre of mass as a weighted sum of the joints (weights sum to 1)
COM_WEIGHTS = _com_weights()


def centre_of_mass(joints: np.ndarray) -> np.ndarray:
    """The body's centre of mass (..., 3) of joint positions (..., 15, 3), metres."""
    return np.einsum("j,...ja->...a", COM_WEIGHTS, np.asarray(joints, float))
