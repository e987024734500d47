"""What the vehicle carries, from the controller's mass estimate m̂: the `payload_lost` failsafe's input.

A payload is tracked only once the gripper has closed on something: from a mission's grasp step
(or a gripper command), with the mass estimate at that moment as the baseline; folding the arms to
fly through a gap closes the pads on nothing and starts no tracking (a morph to 70° once raised
"payload lost" from the estimate's ordinary swing). The carried mass is the peak of the estimate
(through PAYLOAD_FILTER_S) above the baseline, and the drop is from that peak to the filtered
estimate now, counted from the end of the grasp step (during it the vehicle sits on the object and
the estimate swings with the contact) and only on ticks where the adaptation runs (a transient is
no payload and no drop).

Pure: `update(now, …)` takes the time and data.
"""

from __future__ import annotations

import math

from mypy_extensions import mypyc_attr

# The monitor follows m̂ through a first-order filter of this time constant: the estimate
# overshoots a grasp and swings within its dead zone (K_p2,z / g), and a drop from the peak of the
# raw estimate raised a false "payload lost" on a slow-motored airframe (campaign grasp:7, seed 0).
PAYLOAD_FILTER_S = 1.0
PAYLOAD_MIN_KG = 0.03  # a smaller rise above the baseline is no payload (the estimate's swing)


@mypyc_attr(serializable=True)
class PayloadMonitor:
    """The baseline, the filtered estimate and its peak while carrying; nothing while not."""

    __slots__ = ("_base_kg", "_mean_kg", "_peak_kg", "_t")

    def __init__(self) -> None:
        self._base_kg: float | None = None  # m̂ when the gripper closed on something (None: carrying nothing)
        self._mean_kg: float | None = None  # m̂ through PAYLOAD_FILTER_S while carrying
        self._peak_kg = 0.0
        self._t = math.nan

    def start(self, base_kg: float | None) -> None:
        """Track a payload with m̂ = `base_kg` as its baseline (None: carrying nothing)."""
        self._base_kg, self._peak_kg, self._mean_kg = base_kg, 0.0, None

    @property
    def carrying(self) -> bool:
        return self._base_kg is not None

    def update(self, now: float, mass_kg: float, *, gripper_closed: bool, grasping: bool, adapting: bool) -> None:
        """One flying tick with the estimate `mass_kg`: the gripper open ends any tracking, a grasp
        step (re)starts it, and otherwise the filtered estimate and its peak follow while adapting."""
        dt, self._t = now - self._t, now
        if not gripper_closed:
            self.start(None)
        elif grasping:
            self.start(mass_kg if self._base_kg is None else self._base_kg)
        elif self._base_kg is not None and adapting:
            mean = self._mean_kg
            if mean is None:
                mean = mass_kg
            elif dt > 0.0:
                weight = dt / PAYLOAD_FILTER_S  # min and max as conditionals (a builtin min costs ~1 300 instructions)
                mean += (mass_kg - mean) * (weight if weight < 1.0 else 1.0)
            self._mean_kg = mean
            self._peak_kg = mean if mean > self._peak_kg else self._peak_kg

    def payload_kg(self) -> float:
        """The carried mass (0: nothing, or less than PAYLOAD_MIN_KG)."""
        if self._base_kg is None:
            return 0.0
        payload = self._peak_kg - self._base_kg
        return payload if payload > PAYLOAD_MIN_KG else 0.0

    def drop_kg(self) -> float:
        """How far the filtered estimate has fallen from its peak while carrying (0: not carrying)."""
        if not self.payload_kg() or self._mean_kg is None:
            return 0.0
        return max(0.0, self._peak_kg - self._mean_kg)
