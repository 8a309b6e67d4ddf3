"""Scripted demonstrators for LIBERO-Long and the pretraining suites (LIBERO-Object, LIBERO-Spatial, and LIBERO-90's
tasks in LIBERO-Long's scenes): controllers that read the simulator's privileged object poses.

No demonstrations of LIBERO ship with the packages midas can install, so they are scripted. A task's script is a
sequence of motion primitives (move the grip site, close or open the gripper, pick an object, carry it over a target,
turn a knob, push a drawer shut), each a generator that yields one 7-d OSC_POSE action per primitive step and
reads the scene between steps, so the whole script is a feedback controller that ``run_expert_episode`` queries step
by step, like Meta-World's experts. Positions are driven by proportional control of the grip site (the controller's
deltas are at most 0.05 m and 0.5 rad a step), the orientation stays top-down except for a yaw, and every carry
clears the tallest object in the scene.

These are low-variance motions unlike the paper's human teleoperation, so success numbers on them compare methods
here, not with the paper. ``SCRIPTS`` says which tasks have a script; ``benchmarks/libero_demos.py`` measures each
on the 50 canonical init states (results/libero/demos.md, results/libero/pretrain_demos.md).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from midas.errors import MidasError

# Grip-site axes (columns) in the world frame for a top-down grasp: the fingers close along world y.
R_TOP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
MAX_DELTA_M, MAX_DELTA_RAD = 0.05, 0.5  # what an action of 1 asks of LIBERO's OSC_POSE controller
OPEN, CLOSED = -1.0, 1.0
# The fingers' collision geoms reach 12.5 mm below the grip site, their pads from 4.4 mm below to 11.6 mm above it
# (measured on the Panda gripper): the site stays this high above an object's base, a few mm off the table.
FINGER_REACH = 0.0145
MAX_OPENING = 0.078  # distance between the open fingers' pads


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_about(axis, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about the unit vector ``axis`` (Rodrigues)."""
    x, y, z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def leaning(direction, tilt: float) -> np.ndarray:
    """Grip-site orientation with the fingers closing across the horizontal ``direction`` and the hand tilted by
    ``tilt`` from top-down so that the fingers point along ``direction`` (0: straight down)."""
    direction = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    across = rot_z(np.arctan2(direction[1], direction[0]))
    return rotation_about(np.cross(direction, [0.0, 0.0, 1.0]), tilt) @ across @ R_TOP_DOWN


def axis_angle(rotation: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle, radians) of a 3x3 rotation matrix."""
    cos = np.clip((np.trace(rotation) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    if angle < 1e-6:
        return np.zeros(3)
    if angle > np.pi - 1e-4:  # near pi: the axis from the symmetric part
        axis = np.sqrt(np.maximum((np.diag(rotation) + 1) / 2, 0))
        k = int(np.argmax(axis))
        axis[np.arange(3) != k] *= np.sign(rotation[k, np.arange(3) != k] + rotation[np.arange(3) != k, k])
        return angle * axis / np.linalg.norm(axis)
    vec = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])
    return angle * vec / (2 * np.sin(angle))


class Scene:
    """Privileged read access to a ChunkedLiberoEnv's simulator: poses, boxes, regions, predicates."""

    def __init__(self, env):
        self.env, self.E = env, env.raw.env
        self.model = self.E.sim.model._model
        self._geoms: dict[str, np.ndarray] = {}

    @property
    def data(self):
        return self.E.sim.data._data

    def grip_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.env._grip_site].copy()

    def grip_rot(self) -> np.ndarray:
        return self.data.site_xmat[self.env._grip_site].reshape(3, 3).copy()

    def finger_gap(self) -> float:
        q = self.data.qpos[self.env._finger_qpos]
        return float(q[0] - q[1])

    def pos(self, name: str) -> np.ndarray:
        """A body's position (objects, fixtures) or a region site's."""
        if name in self.E.obj_body_id:
            return self.data.xpos[self.E.obj_body_id[name]].copy()
        return self.data.site_xpos[self.model.site(name).id].copy()

    def rot(self, name: str) -> np.ndarray:
        return self.data.xmat[self.E.obj_body_id[name]].reshape(3, 3).copy()

    def region_size(self, site: str) -> np.ndarray:
        return np.asarray(self.E.object_sites_dict[site].size, dtype=float)

    def _collision_geoms(self, name: str) -> np.ndarray:
        if name not in self._geoms:
            root, parents = self.E.obj_body_id[name], self.model.body_parentid
            bodies = set()
            for b in range(self.model.nbody):
                x = b
                while x not in (0, root):
                    x = parents[x]
                if x == root and root != 0:
                    bodies.add(b)
            m = self.model
            self._geoms[name] = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] in bodies
                                          and (m.geom_contype[g] or m.geom_conaffinity[g])], dtype=int)
        return self._geoms[name]

    def box(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World-frame bounding box (low, high corners) of an object's collision geoms."""
        geoms = self._collision_geoms(name)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        aabb = self.model.geom_aabb[geoms]  # [G, 6]: centre offset, half sizes, in the geom frame
        local = aabb[:, None, :3] + corners[None] * aabb[:, None, 3:]  # [G, 8, 3]
        rot = self.data.geom_xmat[geoms].reshape(-1, 3, 3)
        world = np.einsum("gij,gkj->gki", rot, local) + self.data.geom_xpos[geoms][:, None]
        return world.reshape(-1, 3).min(axis=0), world.reshape(-1, 3).max(axis=0)

    def tallest_top(self, exclude: str) -> float:
        """The highest top among the scene's other objects (to carry above)."""
        return max(self.box(n)[1][2] for n in self.E.objects_dict if n != exclude)

    def state_of(self, name: str):
        return self.E.object_states_dict[name]

    def contains(self, region: str, obj: str) -> bool:
        return bool(self.state_of(region).check_contain(self.state_of(obj)))

    def on_top(self, region: str, obj: str) -> bool:
        return bool(self.state_of(region).check_ontop(self.state_of(obj)))


class Controller:
    """Motion primitives as generators of primitive actions (``yield from``), closed-loop on the scene."""

    def __init__(self, scene: Scene, gain: float = 1.0):
        self.scene, self.gain = scene, gain
        self.target_rot = R_TOP_DOWN.copy()
        self.grip = OPEN
        self.holding, self.grasp_yaw = False, 0.0  # set by pick()

    def action(self, target: np.ndarray) -> np.ndarray:
        """Move the grip site toward ``target`` at the current target orientation and gripper command."""
        a = np.zeros(7)
        a[:3] = np.clip(self.gain * (target - self.scene.grip_pos()) / MAX_DELTA_M, -1, 1)
        a[3:6] = np.clip(axis_angle(self.target_rot @ self.scene.grip_rot().T) / MAX_DELTA_RAD, -1, 1)
        a[6] = self.grip
        return a

    def move(self, target, tol: float = 0.01, limit: int = 150, hold: int = 0, stall: int = 0) -> Iterator[np.ndarray]:
        """Servo the grip site to ``target`` until within ``tol`` (or ``limit`` steps), then ``hold`` steps more;
        with ``stall``, also stop once the grip has moved less than 2 mm over the last ``stall`` steps (it rests
        on something), so that no demonstration pushes in place for the rest of ``limit``."""
        target = np.asarray(target, dtype=float)
        path = [self.scene.grip_pos()]
        for _ in range(limit):
            if np.linalg.norm(target - path[-1]) < tol:
                break
            if stall and len(path) > stall and np.linalg.norm(path[-1] - path[-1 - stall]) < 0.002:
                break
            yield self.action(target)
            path.append(self.scene.grip_pos())
        for _ in range(hold):
            yield self.action(target)

    def stay(self, steps: int) -> Iterator[np.ndarray]:
        target = self.scene.grip_pos()
        for _ in range(steps):
            yield self.action(target)

    def set_gripper(self, command: float, steps: int = 12) -> Iterator[np.ndarray]:
        self.grip = command
        yield from self.stay(steps)

    def lift_to(self, z: float, tol: float = 0.02) -> Iterator[np.ndarray]:
        here = self.scene.grip_pos()
        yield from self.move([here[0], here[1], max(z, here[2])], tol=tol)

    # -- grasps -----------------------------------------------------------------------------------------------------
    def pick(self, obj: str, at: Callable[[], tuple[np.ndarray, float]] | None = None,
             depth: float | None = None, tries: int = 3, clearance: float = 0.1,
             stall: int = 0) -> Iterator[np.ndarray]:
        """Grasp ``obj`` from above and lift it 5 cm; sets ``self.holding``. ``at()`` gives the grasp point's xy and
        yaw (default: ``top_grasp``), ``depth`` how far below the object's top the grip site goes
        (default: 3 cm, or the pads centred on an object shorter than that; never below FINGER_REACH over its
        base); with ``stall`` the descent ends where the hand comes to rest (``move``)."""
        scene = self.scene
        self.holding = False
        for attempt in range(tries):
            low, high = scene.box(obj)
            height = high[2] - low[2]
            # near the top of a tall object; pads centred on a short one (their centre is 3.6 mm above the site)
            z = high[2] - depth if depth is not None else max(high[2] - 0.03, low[2] + height / 2 - 0.0036)
            z = max(z, low[2] + FINGER_REACH)
            xy, yaw = at() if at is not None else top_grasp(scene, obj, z)
            self.target_rot, self.grasp_yaw = rot_z(yaw) @ R_TOP_DOWN, yaw
            if attempt:
                yield from self.set_gripper(OPEN, 8)
            safe = max(scene.grip_pos()[2], high[2] + clearance)
            yield from self.lift_to(safe)
            yield from self.move([xy[0], xy[1], safe], tol=0.01)
            yield from self.move([xy[0], xy[1], z], tol=0.006, limit=100, hold=3, stall=stall)
            yield from self.set_gripper(CLOSED, 12)
            start = scene.pos(obj)[2]
            yield from self.move(scene.grip_pos() + [0, 0, 0.05], tol=0.01, limit=30)
            # lifted with it, and the fingers not shut on nothing (a mug wall leaves a gap of ~5 mm)
            self.holding = scene.finger_gap() > 0.003 and scene.pos(obj)[2] - start > 0.02
            if self.holding:
                return

    def turn(self, yaw: float, limit: int = 40) -> Iterator[np.ndarray]:
        """Turn the top-down grasp to ``yaw`` in place."""
        self.target_rot = rot_z(yaw) @ R_TOP_DOWN
        target = self.scene.grip_pos()
        for _ in range(limit):
            if np.linalg.norm(axis_angle(self.target_rot @ self.scene.grip_rot().T)) < 0.05:
                break
            yield self.action(target)

    def carry_and_release(self, obj: str, xy, bottom_z: float, release_above: float = 0.02, clear: tuple = (),
                          yaw: float | None = None) -> Iterator[np.ndarray]:
        """Carry the held ``obj`` above the scene (its objects and the fixtures in ``clear``), turned to ``yaw`` if
        given, so that its body origin comes over ``xy``; lower it until its bottom is ``release_above`` over
        ``bottom_z``, open and retreat upward."""
        scene = self.scene
        grip_over_bottom = scene.grip_pos()[2] - scene.box(obj)[0][2]
        top = max([scene.tallest_top(obj)] + [scene.box(name)[1][2] for name in clear])
        carry = max(bottom_z + 0.06, top + 0.03) + grip_over_bottom
        yield from self.lift_to(carry)
        if yaw is not None:
            yield from self.turn(yaw)
        goal = np.asarray(xy, dtype=float) + scene.grip_pos()[:2] - scene.pos(obj)[:2]  # grasps are off-origin
        yield from self.move([goal[0], goal[1], carry], tol=0.01)
        yield from self.move([goal[0], goal[1], bottom_z + grip_over_bottom + release_above], tol=0.01, limit=80)
        yield from self.set_gripper(OPEN, 10)
        yield from self.move(scene.grip_pos() + [0, 0, 0.08], tol=0.02, limit=60)

    def pick_and_place(self, obj: str, place: Callable[[], tuple[np.ndarray, float]], done: Callable[[], bool],
                       rounds: int = 2, release_above: float = 0.02, clear: tuple = (),
                       place_yaw: Callable[[float], float] | None = None, **pick) -> Iterator[np.ndarray]:
        """Pick ``obj`` and release it where ``place()`` says (xy of its body origin, the z of its bottom), again
        until ``done()``; ``place_yaw(grasp_yaw)`` turns the grasp on the way."""
        for _ in range(rounds):
            yield from self.pick(obj, **pick)
            if not self.holding:
                continue
            xy, bottom = place()
            yaw = place_yaw(self.grasp_yaw) if place_yaw is not None else None
            yield from self.carry_and_release(obj, xy, bottom, release_above, clear, yaw)
            if done():
                return

    def push(self, start, direction, done: Callable[[], bool], tilt: float = 0.0, distance: float = 0.25,
             limit: int = 120, above: float = 0.1) -> Iterator[np.ndarray]:
        """Come down to ``start`` from ``above`` it with the gripper closed, its fingers turned across ``direction``
        and tilted by ``tilt`` (radians) to lead the hand (which would hit what stands beyond the pushed part), then
        drive the grip site along ``direction`` (up to ``distance``) until ``done()``; back off and rise."""
        start, direction = np.asarray(start, dtype=float), np.asarray(direction, dtype=float)
        direction = direction / np.linalg.norm(direction)
        self.target_rot, self.grip = leaning(direction, tilt), CLOSED  # the hand's wide side faces the push
        yield from self.lift_to(start[2] + above)
        yield from self.move(start + [0, 0, above], tol=0.01)
        yield from self.move(start, tol=0.008, limit=80)
        goal = start + distance * direction
        for _ in range(limit):
            if done():
                break
            yield self.action(goal)
        yield from self.move(self.scene.grip_pos() - 0.03 * direction, tol=0.01, limit=20)
        yield from self.lift_to(start[2] + above)
        self.target_rot = R_TOP_DOWN.copy()

    def pick_by_handle(self, obj: str, bar: np.ndarray, direction, tilt: float) -> Iterator[np.ndarray]:
        """Pinch a vertical handle bar at ``bar`` with the fingers leaning along ``direction`` (toward the object),
        coming in from behind the bar, and lift the object 1 cm; sets ``self.holding``."""
        self.grip = OPEN
        yield from self.lift_to(1.1)
        self.target_rot = leaning(direction, tilt)
        yield from self.stay(30)
        approach = self.target_rot[:, 2]  # the grip site's z axis: where the fingers point
        behind = bar - 0.10 * approach
        yield from self.move(behind + [0, 0, 0.05], tol=0.01)
        yield from self.move(behind, tol=0.008)
        yield from self.move(bar + 0.002 * approach, tol=0.005, limit=100, hold=5)
        yield from self.set_gripper(CLOSED, 15)
        start = self.scene.pos(obj)[2]
        yield from self.move(self.scene.grip_pos() + [0, 0, 0.01], tol=0.005, limit=20)
        self.holding = self.scene.finger_gap() > 0.003 and self.scene.pos(obj)[2] - start > 0.005

    def insert(self, obj: str, xy, floor: float, via: tuple = ()) -> Iterator[np.ndarray]:
        """Slide the held ``obj`` horizontally, 1.5 cm above ``floor``, through the ``via`` points until its body
        origin is over ``xy``; set it down, open, and draw the hand back the way the fingers point."""
        scene = self.scene
        lift = floor + 0.015 - scene.box(obj)[0][2]
        yield from self.move(scene.grip_pos() + [0, 0, max(lift, 0.0)], tol=0.01, limit=60)
        offset = scene.grip_pos() - scene.pos(obj)
        height = scene.grip_pos()[2]
        for point in (*via, xy):
            goal = np.asarray(point, dtype=float) + offset[:2]
            yield from self.move([goal[0], goal[1], height], tol=0.008 if point is xy else 0.02, limit=150)
        yield from self.move([goal[0], goal[1], floor + 0.005 + offset[2]], tol=0.006, limit=60)
        yield from self.set_gripper(OPEN, 12)
        yield from self.move(scene.grip_pos() - 0.12 * self.target_rot[:, 2], tol=0.01, limit=60)

    def close_door(self, joint: str, closed: Callable[[], bool], radius: float, z: float,
                   limit: int = 200) -> Iterator[np.ndarray]:
        """Swing a door on a vertical hinge (``joint``, opening at negative angles, its closed leaf along the hinge
        frame's +x) shut: the closed fingers press its outer face ``radius`` from the hinge, at height ``z``, and
        lead it along its arc until ``closed()``."""
        scene = self.scene
        model = scene.model
        jid = model.joint(joint).id
        hinge = scene.data.xanchor[jid].copy()

        def angle() -> float:
            return float(scene.data.qpos[model.jnt_qposadr[jid]])

        def leaf(phi: float) -> np.ndarray:  # the leaf's direction from the hinge
            return np.array([np.cos(phi), np.sin(phi), 0.0])

        def sweep(phi: float) -> np.ndarray:  # where the leaf moves as it closes
            return np.array([-np.sin(phi), np.cos(phi), 0.0])

        self.grip = CLOSED
        yield from self.lift_to(z + 0.11)  # rise before turning the hand top-down: turning near the leaf swings it
        self.target_rot = R_TOP_DOWN.copy()
        yield from self.stay(20)
        start = hinge + radius * leaf(angle()) - 0.05 * sweep(angle())  # behind the leaf's outer face
        start[2] = z
        yield from self.move([start[0], start[1], z + 0.11], tol=0.01)
        yield from self.move(start, tol=0.008, limit=80)
        for _ in range(limit):
            if closed():
                break
            phi = angle()
            target = hinge + radius * leaf(min(phi + 0.25, 0.15)) - 0.01 * sweep(phi)
            target[2] = z
            yield self.action(target)
        yield from self.move(scene.grip_pos() - 0.04 * sweep(angle()), tol=0.01, limit=20)

    def turn_knob(self, knob_body: str, z: float, angle: float = 1.0) -> Iterator[np.ndarray]:
        """Grasp a knob from above and turn it by ``angle`` (radians, a yaw ramp), then let go."""
        scene = self.scene
        centre = scene.data.xpos[scene.model.body(knob_body).id].copy()
        self.target_rot, self.grip = R_TOP_DOWN.copy(), OPEN
        yield from self.lift_to(1.08)
        yield from self.move([centre[0], centre[1], 1.08], tol=0.01)
        yield from self.move([centre[0], centre[1], z], tol=0.006, limit=100, hold=3)
        yield from self.set_gripper(CLOSED, 12)
        for k in range(60):
            self.target_rot = rot_z(min(angle, (k + 1) * angle / 40)) @ R_TOP_DOWN
            yield self.action(np.array([centre[0], centre[1], z]))
        yield from self.set_gripper(OPEN, 8)
        self.target_rot = R_TOP_DOWN.copy()
        yield from self.move([centre[0], centre[1], 1.08], tol=0.02, limit=60)


HAND_HALF_SIZE = (0.035, 0.105)  # the hand, from 2.4 cm above the grip site up: half extents across / along the
# fingers' closing axis (the Panda hand's collision geoms)
HAND_ABOVE_SITE = 0.024


def top_grasp(scene: Scene, obj: str, site_z: float) -> tuple[np.ndarray, float]:
    """A top-down grasp of a box-like object: fingers across its narrower horizontal side, at the point along its
    length where the hand (wide along the closing axis) overlaps least with taller neighbours."""
    low, high = scene.box(obj)
    size, centre = high[:2] - low[:2], (low[:2] + high[:2]) / 2
    across = int(np.argmin(size))  # world axis the fingers close along
    length = 1 - across
    half_hand = np.empty(2)
    half_hand[across], half_hand[length] = HAND_HALF_SIZE[1], HAND_HALF_SIZE[0]
    reach = max(0.0, size[length] / 2 - 0.015)  # keep the pads 1.5 cm in from the object's ends
    obstacles = [scene.box(n) for n in scene.E.objects_dict if n != obj]
    obstacles = [(lo[:2], hi[:2]) for lo, hi in obstacles if hi[2] > site_z + HAND_ABOVE_SITE]

    def overlap(xy: np.ndarray) -> float:
        area = 0.0
        for lo, hi in obstacles:
            sides = np.minimum(hi, xy + half_hand) - np.maximum(lo, xy - half_hand)
            area += float(np.prod(np.clip(sides, 0, None)))
        return area

    candidates = []
    for shift in np.linspace(-reach, reach, 7):
        xy = centre.copy()
        xy[length] += shift
        candidates.append((overlap(xy), abs(shift), xy))
    best = min(candidates, key=lambda c: (c[0], c[1]))[2]
    return best, (0.0 if across == 1 else np.pi / 2)  # at yaw 0 the fingers close along world y


def rim_grasp(scene: Scene, vessel: str, inset: float = 0.004, along: int | None = None) -> tuple[np.ndarray, float]:
    """Where to grasp a mug or bowl: on its rim's wall at the side away from the handle, fingers across the wall.

    The handle makes the box longer along one horizontal axis; it lies on the side of that axis away from most of
    the collision geoms (the wall pieces outnumber the handle's). The grasp point is the opposite box face, moved in
    by ``inset`` onto the wall, and the fingers close along that axis.
    """
    low, high = scene.box(vessel)
    centre = (low[:2] + high[:2]) / 2
    along = int(np.argmax(high[:2] - low[:2])) if along is None else along  # a bowl has no handle: either axis
    geoms = scene.data.geom_xpos[scene._collision_geoms(vessel)][:, along]
    handle_high = centre[along] > geoms.mean()
    xy = centre.copy()
    xy[along] = low[along] + inset if handle_high else high[along] - inset
    return xy, (0.0 if along == 1 else np.pi / 2)  # at yaw 0 the fingers close along world y


# -- the tasks ---------------------------------------------------------------------------------------------------------
BASKET = "basket_1_contain_region"
STOVE = "flat_stove_1_cook_region"
MOKA_YAW = 2.0944  # 120 degrees: the fingers close across the pot's narrow waist, away from the handle
BASKET_SLOTS = ((0.0, -0.03), (0.0, 0.03))  # side by side inside the basket


def _into_basket(c: Controller, objects: tuple[str, str]) -> Iterator[np.ndarray]:
    scene = c.scene
    for obj, offset in zip(objects, BASKET_SLOTS):
        def place(offset=offset):
            return scene.pos(BASKET)[:2] + np.asarray(offset), scene.box("basket_1")[1][2]
        yield from c.pick_and_place(obj, place, lambda obj=obj: scene.contains(BASKET, obj))


def _onto_stove(c: Controller, pots: tuple[tuple[str, tuple[float, float]], ...]) -> Iterator[np.ndarray]:
    scene = c.scene
    for pot, offset in pots:
        def place(offset=offset):
            return scene.pos(STOVE)[:2] + np.asarray(offset), 0.93 + 0.005  # the burner plate's top
        yield from c.pick_and_place(pot, place, lambda pot=pot: scene.on_top(STOVE, pot), release_above=0.01,
                                    at=lambda pot=pot: (scene.pos(pot)[:2], MOKA_YAW), depth=0.045, stall=5)


def _mug_onto(c: Controller, mug: str, plate: str) -> Iterator[np.ndarray]:
    """A mug onto a plate: LIBERO's On wants the two body origins within 3 cm and in contact."""
    scene = c.scene
    yield from c.pick_and_place(mug, lambda: (scene.pos(plate)[:2], scene.box(plate)[1][2]),
                                lambda: scene.on_top(plate, mug), at=lambda: rim_grasp(scene, mug), depth=0.025)


def _onto_region(c: Controller, obj: str, region: str, away_from: str, shift: float = 0.03) -> Iterator[np.ndarray]:
    """An object onto a table region (its body origin inside the region's box), set down on the table ``shift``
    beyond the region's centre as seen from ``away_from``, so that the opening fingers miss what stands there."""
    scene = c.scene
    table = scene.box(obj)[0][2]

    def place():
        centre = scene.pos(region)[:2]
        direction = centre - scene.pos(away_from)[:2]
        return centre + shift * direction / np.linalg.norm(direction), table

    yield from c.pick_and_place(obj, place, lambda: scene.on_top(region, obj))


def soup_and_sauce(c: Controller) -> Iterator[np.ndarray]:
    yield from _into_basket(c, ("alphabet_soup_1", "tomato_sauce_1"))


def cheese_and_butter(c: Controller) -> Iterator[np.ndarray]:
    yield from _into_basket(c, ("cream_cheese_1", "butter_1"))


def soup_and_cheese(c: Controller) -> Iterator[np.ndarray]:
    yield from _into_basket(c, ("alphabet_soup_1", "cream_cheese_1"))


def stove_and_moka(c: Controller) -> Iterator[np.ndarray]:
    yield from c.turn_knob("flat_stove_1_button", z=0.952)  # the knob's ridge height on LIBERO's flat stove
    yield from _onto_stove(c, (("moka_pot_1", (0.0, 0.0)),))


def both_mokas(c: Controller) -> Iterator[np.ndarray]:
    yield from _onto_stove(c, (("moka_pot_1", (0.05, 0.0)), ("moka_pot_2", (-0.05, 0.0))))


def bowl_in_drawer(c: Controller) -> Iterator[np.ndarray]:
    """The bowl into the open bottom drawer, then the drawer closed (LIBERO-Long's KITCHEN_SCENE4 task)."""
    yield from bowl_into_bottom_drawer(c)
    yield from close_bottom_drawer(c)


def bowl_into_bottom_drawer(c: Controller) -> Iterator[np.ndarray]:
    """The black bowl into the open bottom drawer of the white cabinet.

    The open drawer's free opening (between its front wall and the middle drawer's front) is barely wider than the
    bowl along y, so the fingers close across the rim along x, the drawer's width. Offsets are from the cabinet's
    geometry (white_cabinet, measured in the drawer bodies' frames, which are not rotated in KITCHEN_SCENE4).
    """
    scene, bowl, region = c.scene, "akita_black_bowl_1", "white_cabinet_1_bottom_region"
    bottom = scene.model.body("white_cabinet_1_cabinet_bottom").id
    middle = scene.model.body("white_cabinet_1_cabinet_middle").id

    def place():
        front_wall, middle_front = scene.data.xpos[bottom][1] - 0.064, scene.data.xpos[middle][1] - 0.109
        return (np.array([scene.data.xpos[bottom][0], (front_wall + middle_front) / 2]),
                scene.data.xpos[bottom][2] + 0.021)  # the drawer's floor

    yield from c.pick_and_place(bowl, place, lambda: scene.contains(region, bowl),
                                at=lambda: rim_grasp(scene, bowl, along=0), depth=0.015, release_above=0.01)


def close_bottom_drawer(c: Controller) -> Iterator[np.ndarray]:
    """Push the white cabinet's open bottom drawer by its front panel until the drawer counts as closed: the outer
    face, 3 cm above the drawer body's origin, with the fingers tilted 0.9 rad forward (upright, the hand meets the
    middle drawer's handle 5 mm before the drawer closes)."""
    scene = c.scene
    bottom = scene.model.body("white_cabinet_1_cabinet_bottom").id
    closed = scene.state_of("white_cabinet_1_bottom_region")
    panel = scene.data.xpos[bottom] + [0.0, -0.078 - 0.02, 0.03]
    yield from c.push(panel, [0, 1, 0], closed.is_close, tilt=0.9, limit=100)


def book_in_caddy(c: Controller, compartment: str = "back") -> Iterator[np.ndarray]:
    """The standing book into one of the caddy's compartments (LIBERO-Long's: the back one), slots narrow along x:
    grasped across its thickness (the book body's x axis), turned so that its thickness lies along x, lowered in from
    above the caddy."""
    scene, book, region = c.scene, "black_book_1", f"desk_caddy_1_{compartment}_contain_region"

    def across_thickness():
        thickness = scene.rot(book)[:, 0]
        low, high = scene.box(book)
        yaw = np.arctan2(thickness[1], thickness[0]) - np.pi / 2
        return (low[:2] + high[:2]) / 2, float((yaw + np.pi / 2) % np.pi - np.pi / 2)  # the fingers are symmetric:
        # the equivalent yaw within 90 degrees of the start keeps the wrist inside its joint range

    def fingers_along_x(yaw: float) -> float:  # the nearest yaw at which the fingers close along x
        return yaw + (np.pi / 2 - yaw + np.pi / 2) % np.pi - np.pi / 2

    floor = scene.pos(region)[2] - scene.region_size(region)[2]  # the lowest origin the region holds
    yield from c.pick_and_place(book, lambda: (scene.pos(region)[:2], floor), lambda: scene.contains(region, book),
                                clear=("desk_caddy_1",), place_yaw=fingers_along_x, at=across_thickness, depth=0.03,
                                release_above=0.01)


HANDLE_TILT = 1.0  # rad from top-down: fingers toward the mug and down at its handle (1.3 is out of the arm's reach)
# The microwave's cavity in its body frame (LIBERO's microwave, not rotated in LIBERO-Long): its front plane and floor
# top; where the mug goes (its origin) and, first, a point in front of the cavity on the side away from the hinge,
# because the hand, 21 cm wide along the fingers' closing axis, would meet a door opened less than ~80 degrees
# on a straight path, and the cavity's right frame at its end.
MICROWAVE_FRONT, MICROWAVE_FLOOR = -0.088, 0.024
MUG_INSIDE, MUG_APPROACH = (-0.03, MICROWAVE_FRONT + 0.085), (0.005, MICROWAVE_FRONT - 0.10)


def handle_bar(scene: Scene, mug: str) -> tuple[np.ndarray, np.ndarray]:
    """The handle's outermost collision geom (its vertical bar) and the horizontal direction from it to the mug."""
    geoms = scene._collision_geoms(mug)
    low, high = scene.box(mug)
    along = int(np.argmax(high[:2] - low[:2]))
    positions = scene.data.geom_xpos[geoms]
    handle_high = (low[along] + high[along]) / 2 > positions[:, along].mean()  # as in rim_grasp
    bar = positions[np.argmax(positions[:, along]) if handle_high else np.argmin(positions[:, along])].copy()
    direction = np.zeros(3)
    direction[along] = -1.0 if handle_high else 1.0
    return bar, direction


def mug_in_microwave(c: Controller) -> Iterator[np.ndarray]:
    """The mug into the open microwave, then the door shut.

    A top-down grasp cannot put the mug inside (the hand above it meets the microwave's top), so the fingers pinch
    the mug's handle leaning in from behind it, slide the mug over the cavity's floor until the handle has passed
    the door's plane, and draw back; then the closed fingers swing the door shut by its outer face.
    """
    scene, mug, region = c.scene, "white_yellow_mug_1", "microwave_1_heating_region"
    for _ in range(2):
        bar, direction = handle_bar(scene, mug)
        yield from c.pick_by_handle(mug, bar, direction, HANDLE_TILT)
        if not c.holding:
            continue
        body = scene.pos("microwave_1")
        yield from c.insert(mug, body[:2] + MUG_INSIDE, floor=body[2] + MICROWAVE_FLOOR, via=(body[:2] + MUG_APPROACH,))
        if scene.contains(region, mug):
            break
    yield from close_microwave(c)


def close_microwave(c: Controller) -> Iterator[np.ndarray]:
    """The open microwave's door swung shut by its outer face."""
    door = c.scene.state_of("microwave_1")
    yield from c.close_door("microwave_1_microjoint", door.is_close, radius=0.18, z=1.09)


def mug_and_pudding(c: Controller) -> Iterator[np.ndarray]:
    yield from _mug_onto(c, "porcelain_mug_1", "plate_1")
    yield from _onto_region(c, "chocolate_pudding_1", "living_room_table_plate_right_region", away_from="plate_1")


def two_mugs(c: Controller) -> Iterator[np.ndarray]:
    yield from _mug_onto(c, "porcelain_mug_1", "plate_1")
    yield from _mug_onto(c, "white_yellow_mug_1", "plate_2")


# -- the pretraining suites: one script each, the task's object read from the BDDL's objects of interest ------------
def object_into_basket(c: Controller) -> Iterator[np.ndarray]:
    """The first object of interest (a box, can or bottle) into the basket: LIBERO-Object's floor scene, and the
    tables of LIBERO-90's LIVING_ROOM_SCENE1 and 2 (LIBERO-Long's basket scenes)."""
    scene = c.scene
    obj = scene.E.obj_of_interest[0]
    yield from c.pick_and_place(obj, lambda: (scene.pos(BASKET)[:2], scene.box("basket_1")[1][2]),
                                lambda: scene.contains(BASKET, obj))


def bowl_onto_plate(c: Controller) -> Iterator[np.ndarray]:
    """LIBERO-Spatial: the black bowl the instruction means (the first object of interest; the other bowl is a
    distractor) onto the plate, grasped by its rim.

    The fingers close along x, so that the hand's narrow side faces the wooden cabinet behind (-y) a bowl in its open
    top drawer, and the carry clears the cabinet, which a bowl can start on (every LIBERO-Spatial task has the same
    scene: the cabinet, a stove, a cookie box, a ramekin, the plate and two bowls)."""
    scene = c.scene
    bowl, plate = scene.E.obj_of_interest[0], "plate_1"
    yield from c.pick_and_place(bowl, lambda: (scene.pos(plate)[:2], scene.box(plate)[1][2]),
                                lambda: scene.on_top(plate, bowl), at=lambda: rim_grasp(scene, bowl, along=0),
                                depth=0.015, clear=("wooden_cabinet_1",))


# -- LIBERO-90's tasks in LIBERO-Long's scenes: single steps of LIBERO-Long's scripts ------------------------------
def mug_onto_plate(c: Controller) -> Iterator[np.ndarray]:
    """The first object of interest (a mug) onto the second (a plate), grasped by its rim."""
    mug, plate = c.scene.E.obj_of_interest[:2]
    yield from _mug_onto(c, mug, plate)


def moka_onto_stove(c: Controller) -> Iterator[np.ndarray]:
    yield from _onto_stove(c, (("moka_pot_1", (0.0, 0.0)),))


def stove_on(c: Controller) -> Iterator[np.ndarray]:
    yield from c.turn_knob("flat_stove_1_button", z=0.952)


def stove_off(c: Controller) -> Iterator[np.ndarray]:
    yield from c.turn_knob("flat_stove_1_button", z=0.952, angle=-1.0)


def pudding_beside_plate(side: str) -> Callable[[Controller], Iterator[np.ndarray]]:
    def script(c: Controller) -> Iterator[np.ndarray]:
        yield from _onto_region(c, "chocolate_pudding_1", f"living_room_table_plate_{side}_region",
                                away_from="plate_1")
    script.__name__ = f"pudding_{side}_of_plate"
    return script


def book_in_compartment(compartment: str) -> Callable[[Controller], Iterator[np.ndarray]]:
    def script(c: Controller) -> Iterator[np.ndarray]:
        yield from book_in_caddy(c, compartment)
    script.__name__ = f"book_in_{compartment}_compartment"
    return script


SCRIPTS: dict[str, Callable[[Controller], Iterator[np.ndarray]]] = {
    "libero-10-0": soup_and_sauce,
    "libero-10-1": cheese_and_butter,
    "libero-10-2": stove_and_moka,
    "libero-10-3": bowl_in_drawer,
    "libero-10-4": two_mugs,
    "libero-10-5": book_in_caddy,
    "libero-10-6": mug_and_pudding,
    "libero-10-7": soup_and_cheese,
    "libero-10-8": both_mokas,
    "libero-10-9": mug_in_microwave,
    **{f"libero-object-{i}": object_into_basket for i in range(10)},
    **{f"libero-spatial-{i}": bowl_onto_plate for i in range(10)},
    "libero-90-19": moka_onto_stove,
    "libero-90-20": stove_on,
    "libero-90-22": close_bottom_drawer,
    "libero-90-24": bowl_into_bottom_drawer,
    "libero-90-33": close_microwave,
    "libero-90-38": moka_onto_stove,  # moka_pot_1 is the right one
    "libero-90-39": stove_off,
    **{f"libero-90-{i}": object_into_basket for i in range(46, 55)},
    **{f"libero-90-{i}": mug_onto_plate for i in (65, 66, 67, 68, 71, 72)},
    "libero-90-69": pudding_beside_plate("left"),
    "libero-90-70": pudding_beside_plate("right"),
    "libero-90-74": book_in_compartment("left"),
}
"""midas task name -> its script."""


class LiberoScriptedExpert:
    """The scripted demonstrator of one LIBERO task, queried per primitive step (``act``) after ``start``."""

    def __init__(self, env):
        if env.task.name not in SCRIPTS:
            raise MidasError(f"No scripted demonstrator for {env.task.name} ({env.instruction!r}): expected one of"
                             f" {', '.join(SCRIPTS)}.")
        self.env, self._script = env, SCRIPTS[env.task.name]
        self._steps: Iterator[np.ndarray] | None = None

    def start(self) -> None:
        """Begin a new episode (after the env's reset): the scene is indexed and the script starts over."""
        self.controller = Controller(Scene(self.env))
        self._steps = self._script(self.controller)

    def act(self, state: np.ndarray) -> np.ndarray:
        """The next action; once the script has run out, hold still with the gripper open."""
        if self._steps is None:
            self.start()
        action = next(self._steps, None)
        if action is None:
            self.controller.grip = OPEN
            action = self.controller.action(self.controller.scene.grip_pos())
        return np.clip(action, -1.0, 1.0).astype(np.float32)
