"""Mount drivers: one small interface, one module per kind of hardware."""

from mount_svc.drivers.base import DriverError, DriverPose, MountDriver

__all__ = ["DriverError", "DriverPose", "MountDriver", "make_driver"]


def make_driver(name: str, rt) -> MountDriver:
    if name == "sim":
        from mount_svc.drivers.sim import SimMountDriver

        return SimMountDriver(rt.bus)
    raise ValueError(f"unknown mount driver {name!r}; known: sim")
