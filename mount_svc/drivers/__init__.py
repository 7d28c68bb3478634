"""Mount drivers: one small interface, one module per kind of hardware."""

from mount_svc.drivers.base import DriverError, DriverPose, LinkDown, MountDriver

__all__ = ["DriverError", "DriverPose", "LinkDown", "MountDriver", "make_driver"]
DRIVERS = ("sim", "rotctld")


def make_driver(mount, rt) -> MountDriver:
    """The driver a [mount] section names (shared.config.MountConfig)."""
    if mount.driver == "sim":
        from mount_svc.drivers.sim import SimMountDriver

        return SimMountDriver(rt.bus)
    if mount.driver == "rotctld":
        from mount_svc.drivers.rotctld import RotctldDriver

        return RotctldDriver(mount.rotctld)
    raise ValueError(f"unknown mount driver {mount.driver!r}; known: {', '.join(DRIVERS)}")
