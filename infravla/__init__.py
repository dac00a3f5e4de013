"""InfraVLA Workbench: navigation policies that read a warehouse's ceiling cameras, and the tools to
train, run and probe them. The policy interface (any policy, not only ours) is importable from here:
``infravla.Policy``, ``infravla.Observation``, ``infravla.CameraView``, ``infravla.PolicySpec``
(docs/policies.md)."""

from infravla.policy.protocol import CameraView, Observation, Policy, PolicyError, PolicySpec

__all__ = ["CameraView", "Observation", "Policy", "PolicyError", "PolicySpec"]
