"""The parallel-jaw gripper of the synthetic scenes and the grasp trials: `SceneGripper`, its size, reach and
force, as a scene's ``gripper`` record holds it (``scene.json``; ``gripper=`` of ``effgrasp-synth``,
conf/synth.yaml). The labels (`effgrasp.synth.labels`) choose openings and check grasps with it; the trials
(`effgrasp.synth.trials`) build it in pybullet.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class SceneGripper:
    """A parallel-jaw gripper, metres and degrees.

    Attributes:
        max_opening: largest distance between the fingers' inner faces.
        finger_thickness: finger size along the opening direction.
        finger_length: finger size along z (fingertip to palm).
        finger_depth: how far the fingertips go below the surface seen at the grasp centre.
        min_height: the lowest fingertip height above the plane (the descent is clamped there).
        clearance: free space left between each finger and the object when a label's opening is chosen.
        jaw_widths: the finger widths (along the jaw direction) that labels are written for.
        friction_deg: half-angle of the friction cone the analytic antipodal check accepts (30°: a margin
            under the 45° of the simulated fingers and objects, whose friction coefficients are 1).
        close_force: finger force limit in newtons (simulation).
    """

    max_opening: float = 0.085
    finger_thickness: float = 0.01
    finger_length: float = 0.05
    finger_depth: float = 0.02
    min_height: float = 0.004
    clearance: float = 0.005
    jaw_widths: tuple[float, ...] = field(default=(0.01, 0.02, 0.03))
    friction_deg: float = 30.0
    close_force: float = 40.0

    def to_dict(self) -> dict[str, Any]:
        record = asdict(self)
        record["jaw_widths"] = list(self.jaw_widths)
        return record

    @classmethod
    def from_dict(cls, record: dict[str, Any]) -> SceneGripper:
        values = dict(record)
        values["jaw_widths"] = tuple(values.get("jaw_widths", cls.jaw_widths))
        return cls(**values)
