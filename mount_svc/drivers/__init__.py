"""Mount drivers: one small interface, one module per kind of hardware, one factory each here,
by the name a [mount] section gives (shared.config.MOUNT_DRIVERS)."""

from mount_svc.drivers.base import DriverError, DriverPose, LinkDown, MountDriver
from shared.config import MOUNT_DRIVERS


def _sim(mount, rt) -> MountDriver:
    from mount_svc.drivers.sim import SimMountDriver

    return SimMountDriver(rt.bus)


def _rotctld(mount, rt) -> MountDriver:
    from mount_svc.drivers.rotctld import RotctldDriver

    return RotctldDriver(mount.rotctld)


DRIVERS = {"sim": _sim, "rotctld": _rotctld}
assert tuple(DRIVERS) == MOUNT_DRIVERS, "a mount driver without a factory, or a factory without a name"


def make_driver(mount, rt) -> MountDriver:
    """The driver a [mount] section names (shared.config.MountConfig)."""
    factory = DRIVERS.get(mount.driver)
    if factory is None:
        raise ValueError(f"unknown mount driver {mount.driver!r}; known: {', '.join(DRIVERS)}")
    return factory(mount, rt)


__all__ = ["DRIVERS", "DriverError", "DriverPose", "LinkDown", "MountDriver", "make_driver"]
