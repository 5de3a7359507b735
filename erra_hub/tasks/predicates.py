"""The state predicates of the tasks, one definition each: drawer open / closed, placed in a container
and let go, held and lifted, cut.

The task success checks (``definitions``), the oracle's symbolic state (``base.Symbolic``) and the
skills' success predicates (``skills.skill_succeeded``) all read the world through these, so a task,
its plan and its skills cannot disagree about what "the drawer is closed" means. The geometric tests
underneath (``World.in_fixture``, ``World.in_drawer``, ``World.is_lifted``) are the simulator's.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable

from erra_hub.sim.world import World

OPEN_DRAWER_MIN_M = 0.10  # "open": the tray is pulled out at least this far
CLOSED_DRAWER_MAX_M = 0.012  # "closed"
DRAWER = "drawer"  # the container name of the drawer's tray (the others are the fixtures "bin" and "box")


def drawer_open(world: World) -> bool:
    """There is a drawer and it is pulled out at least ``OPEN_DRAWER_MIN_M``."""
    return world.drawer is not None and world.drawer_opening_m() >= OPEN_DRAWER_MIN_M


def drawer_closed(world: World) -> bool:
    """There is a drawer and it is open at most ``CLOSED_DRAWER_MAX_M``."""
    return world.drawer is not None and world.drawer_opening_m() <= CLOSED_DRAWER_MAX_M


def inside(world: World, key: str, container: str) -> bool:
    """``key`` rests in ``container`` ("bin", "box" or :data:`DRAWER`), held or not."""
    return world.in_drawer(key) if container == DRAWER else world.in_fixture(key, container)


def placed_in(world: World, key: str | None, container: str) -> bool:
    """``key`` is in ``container`` and the hand has let go of it."""
    return (
        key is not None and key in world.objects and inside(world, key, container) and world.held_key() != key
    )


def all_placed_in(world: World, keys: Iterable[str], container: str) -> bool:
    """Every one of ``keys`` is in ``container`` and none is held (True for no keys)."""
    held = world.held_key()
    return all(k in world.objects and inside(world, k, container) and k != held for k in keys)


def held_and_lifted(world: World, role: str | None = None, keys: Collection[str] | None = None) -> bool:
    """Some object is in the hand and lifted off the surface; of ``role`` and among ``keys`` if given."""
    held = world.held_key()
    if held is None or (role is not None and world.objects[held].role != role):
        return False
    if keys is not None and held not in keys:
        return False
    return world.is_lifted(held)


def is_cut(world: World, key: str | None) -> bool:
    """``key`` has been cut into halves."""
    return key is not None and bool(world.halves_of(key))
