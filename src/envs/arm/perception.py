"""Reading the board from a camera: a fixed camera's frames, its calibration, and the colour detector.

The camera observer (`src.envs.arm.observer.CameraObserver`) renders the perception camera offscreen and asks a
detector for the cells of the cubes resting on the table. A detector never guesses: a cube it cannot see whole
(the arm hides it), or sees twice (two candidate blobs), is reported with a reason instead of a cell.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from src.envs.arm.scene import PERCEPTION_CAMERA, SwapCubes
from src.task.world import Cell

# Why a cube has no cell in a detection.
OCCLUDED = "occluded"  # only part of it is in view
UNSEEN = "unseen"  # nothing of it is in view
AMBIGUOUS = "ambiguous"  # more than one candidate
OFF_BOARD = "off_board"  # seen, but off the grid
UNREADABLE = "unreadable"  # the board itself (its markers could not be fitted): no cube is read
BOARD = "board"

LABELS = ("A", "B")


@dataclass(frozen=True)
class Calibration:
    """A pinhole camera as MuJoCo renders it: pixel (u right, v down) of an upright ``width`` x ``height`` frame.

    ``rot``'s columns are the camera's axes in the world (x right, y up; it looks along -z); ``focal`` is in pixels.
    """

    pos: np.ndarray
    rot: np.ndarray
    focal: float
    width: int
    height: int

    @classmethod
    def of_camera(cls, sim, camera: str, width: int, height: int) -> Calibration:
        cid = sim.model.camera_name2id(camera)
        focal = 0.5 * height / np.tan(np.radians(sim.model.cam_fovy[cid]) / 2)
        pos = np.array(sim.data.cam_xpos[cid], dtype=float)
        rot = np.array(sim.data.cam_xmat[cid], dtype=float).reshape(3, 3)
        return cls(pos, rot, float(focal), int(width), int(height))

    def project(self, points) -> np.ndarray:
        """World points (n, 3) -> pixels (n, 2) as (u, v)."""
        cam = (np.atleast_2d(points) - self.pos) @ self.rot  # camera-frame coordinates
        u = self.width / 2 + self.focal * cam[:, 0] / -cam[:, 2]
        v = self.height / 2 - self.focal * cam[:, 1] / -cam[:, 2]
        return np.stack([u, v], axis=1)

    def to_plane(self, u: float, v: float, z: float) -> np.ndarray:
        """The world (x, y) where the ray through pixel (u, v) meets the plane at height ``z``."""
        ray = self.rot @ np.array([(u - self.width / 2) / self.focal, -(v - self.height / 2) / self.focal, -1.0])
        t = (z - self.pos[2]) / ray[2]
        return (self.pos + t * ray)[:2]


def board_view(frame: np.ndarray, calibration: Calibration, scene: SwapCubes, cell_px: int, margin: int) -> np.ndarray:
    """The board seen from above: ``frame`` warped through ``calibration`` so that the plane of the cubes' tops
    becomes a square image of ``grid_size + 2 * margin`` cells of ``cell_px`` pixels, row x and column y of the
    board's cell (x, y) at block (x + margin, y + margin). Through the camera's current pose (the markers' fit), a
    moved camera gives the same view; what the learned detector reads."""
    import cv2

    n = scene.grid_size
    side = (n + 2 * margin) * cell_px
    origin = scene.cell_to_world((0, 0))
    ex, ey = scene.cell_to_world((1, 0)) - origin, scene.cell_to_world((0, 1)) - origin
    top = scene.table_top_z + 2 * scene.cube_half_size
    lo, hi = -margin - 0.5, n + margin - 0.5  # the view's edges, in cells (a cell's centre at its index)
    corners = [(lo, lo), (lo, hi), (hi, hi), (hi, lo)]
    world = [[*(origin + x * ex + y * ey)[:2], top] for x, y in corners]
    image = calibration.project(world) - 0.5  # OpenCV puts a pixel's centre at whole coordinates
    # (column, row) of the view's corners: column is y, row is x.
    view = np.array([[(y - lo) * cell_px - 0.5, (x - lo) * cell_px - 0.5] for x, y in corners])
    warp = cv2.getPerspectiveTransform(image.astype(np.float32), view.astype(np.float32))
    return cv2.warpPerspective(frame, warp, (side, side), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


# How far a frame's marker fit may stray and still be taken: every marker corner reprojected within this (pixels;
# a marker the arm half hides has a corner further off), and the fitted camera within these of where the
# simulator's model puts it (a fit that far off is a wrong fit, not a knocked camera).
FIT_MAX_ERROR_PX = 2.0
FIT_MAX_SHIFT_M = 0.05
FIT_MAX_TURN_DEG = 10.0
# A frame with some markers out of view (a knock takes the near ones past the frame's edge, a dim light or the arm
# loses one) fits the camera's turn alone, about where it stands, from two markers or more: a turn is pinned well by
# any two (either pair alone maps the board within 2 px of a knocked camera: tests/test_board_markers.py), where a
# whole pose from three is loose (centimetres off at a pixel of error). A knock's few mm of shift are under two
# pixels, which the reprojection check bounds.
FIT_MIN_MARKERS = 2
# The model's calibration is the check: where the fit maps the board within this of it (pixels, at most over the
# cells), the camera has not moved and the model's pose, exact where the fit is good to a pixel, is read through.
FIT_SAME_PX = 1.5
# A marker's modules are about 2 pixels wide in the camera's 192 x 192 frame: too few for the detector under a dim
# light or a slant. Found in the frame upsampled this many times (cubic), where they are 4 or more, and mapped back.
# (400 randomised frames: all four markers found in 311 as it stands, in 377 upsampled; docs/perception.md.)
MARKER_UPSAMPLE = 2


class MarkerFit:
    """The camera's pose from the board's ArUco markers (`SwapCubes.fiducial_corners`), checked in every frame.

    The intrinsics are the model's (the camera's field of view). A frame that shows all four markers is fitted
    (OpenCV's ``solvePnP``, corners refined to sub-pixel): a fit whose corners reproject further than
    `FIT_MAX_ERROR_PX`, or whose pose is further from the model's than `FIT_MAX_SHIFT_M` / `FIT_MAX_TURN_DEG`, is no
    fit; one that maps the board as the model does (within `FIT_SAME_PX`) keeps the model's calibration; otherwise the
    fitted pose is the camera's from then on. Fewer markers (or a refused fit) check the current pose: the markers in
    view must reproject through it within `FIT_MAX_ERROR_PX`. Where they do not, two markers or more fit the camera's
    turn about where the current pose stands (`FIT_MIN_MARKERS`), for that frame, within the same bounds. A frame
    that fails, or shows no marker, gives None: the board is unreadable, and no cube is read from it.
    """

    def __init__(self, scene: SwapCubes, nominal: Calibration):
        import cv2

        from src.envs.arm.scene import FIDUCIAL_DICTIONARY

        if not scene.fiducials:
            raise ValueError("the scene has no fiducials to fit: build it with fiducials=True")
        self.nominal, self.corners = nominal, scene.fiducial_corners
        self.current = nominal  # the pose the last full fit gave (the model's until one differs)
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, FIDUCIAL_DICTIONARY))
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.minDistanceToBorder = 1  # a marker near the frame's edge, where a knock of the camera takes it
        params.polygonalApproxAccuracyRate = 0.05  # a small marker's outline is a rough quadrilateral
        self.detector = cv2.aruco.ArucoDetector(dictionary, params)
        f, w, h = nominal.focal, nominal.width, nominal.height
        # OpenCV puts a pixel's centre at whole coordinates, `Calibration` at half ones: its centre is half a pixel up.
        self.K = np.array([[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1]], dtype=float)
        self.last_error_px: float | None = None
        self.last_gap_px: float | None = None
        self.last_markers: list[int] = []
        # The tops of cubes resting at the cells' centres: where the fit and the model are compared.
        n = scene.grid_size
        self.cells = np.array(
            [scene.cell_to_world((x, y)) + [0, 0, scene.cube_half_size] for x in range(n) for y in range(n)]
        )

    def __call__(self, frame: np.ndarray) -> Calibration | None:
        import cv2

        gray = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
        k = MARKER_UPSAMPLE
        found, ids, _ = self.detector.detectMarkers(cv2.resize(gray, None, fx=k, fy=k, interpolation=cv2.INTER_CUBIC))
        seen = {} if ids is None else {int(i): c.reshape(4, 2) for c, i in zip(found, ids.ravel(), strict=True)}
        # Back to the frame's pixels: the upsampled image's pixel u' samples the frame at (u' + 0.5) / k - 0.5.
        seen = {m: (c.astype(float) + 0.5) / k - 0.5 for m, c in seen.items() if m in self.corners}
        self.last_markers, self.last_error_px, self.last_gap_px = sorted(seen), None, None
        if not seen:
            return None
        world = np.concatenate([self.corners[m] for m in self.last_markers])
        image = np.concatenate([seen[m] for m in self.last_markers]) + 0.5  # `Calibration`'s pixels
        n = self.nominal
        if len(seen) == len(self.corners):
            ok, rvec, tvec = cv2.solvePnP(world, image - 0.5, self.K, None)
            if ok:
                r_cv, _ = cv2.Rodrigues(rvec)
                pos = (-r_cv.T @ tvec).ravel()
                rot = r_cv.T @ np.diag([1.0, -1.0, -1.0])  # OpenCV's camera looks along +z, y down; MuJoCo's along -z
                fitted = Calibration(pos, rot, n.focal, n.width, n.height)
                self.last_error_px = self._error(fitted, world, image)
                if self._within_bounds(fitted, self.last_error_px):
                    # Within the fit's own noise of the current pose the camera has not moved: keep the pose, exact
                    # where the fit is good to a pixel.
                    self.last_gap_px = self._gap(fitted, self.current)
                    if self.last_gap_px >= FIT_SAME_PX:
                        self.current = n if self._gap(fitted, n) < FIT_SAME_PX else fitted
                    return self.current
        # Fewer markers, or a fit refused: the current pose where they agree with it, else its turn fitted to them.
        self.last_error_px = self._error(self.current, world, image)
        if self.last_error_px <= FIT_MAX_ERROR_PX:
            return self.current
        if len(seen) < FIT_MIN_MARKERS:
            return None
        turned = self._turned(world, image)
        self.last_error_px = self._error(turned, world, image)
        return turned if self._within_bounds(turned, self.last_error_px) else None

    def _error(self, calibration: Calibration, world: np.ndarray, image: np.ndarray) -> float:
        """How far (pixels, the most of any corner) ``calibration`` puts the markers' corners from where they are."""
        return float(np.linalg.norm(calibration.project(world) - image, axis=1).max())

    def _within_bounds(self, fitted: Calibration, error_px: float) -> bool:
        """A fit that reprojects the corners within `FIT_MAX_ERROR_PX` (``error_px``) and stands within
        `FIT_MAX_SHIFT_M` and `FIT_MAX_TURN_DEG` of the model's pose."""
        turn = np.degrees(np.arccos(np.clip((np.trace(fitted.rot.T @ self.nominal.rot) - 1) / 2, -1, 1)))
        shift = float(np.linalg.norm(fitted.pos - self.nominal.pos))
        return error_px <= FIT_MAX_ERROR_PX and shift <= FIT_MAX_SHIFT_M and turn <= FIT_MAX_TURN_DEG

    def _turned(self, world: np.ndarray, image: np.ndarray) -> Calibration:
        """The current pose turned to fit the markers' corners, its position kept: the rotation that best takes the
        rays through the corners' pixels onto the directions from the camera to the corners (Wahba's problem, solved
        by the SVD as in Kabsch's method)."""
        c = self.current
        rays = np.stack([(image[:, 0] - c.width / 2) / c.focal, -(image[:, 1] - c.height / 2) / c.focal], axis=1)
        rays = np.concatenate([rays, -np.ones((len(image), 1))], axis=1)  # the camera looks along its -z
        towards = world - c.pos
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        u, _, vt = np.linalg.svd(rays.T @ towards)
        rot = vt.T @ np.diag([1.0, 1.0, np.linalg.det(vt.T @ u.T)]) @ u.T
        return Calibration(c.pos, rot, c.focal, c.width, c.height)

    def _gap(self, a: Calibration, b: Calibration) -> float:
        """How far apart (pixels, at most over the cells) two poses put a cube's top."""
        return float(np.linalg.norm(a.project(self.cells) - b.project(self.cells), axis=1).max())


# The robot's own body in a frame is widened by this many pixels before the colour detector leaves it out: the
# blended edges of its coloured parts, and the calibration's error where the camera was knocked.
ROBOT_MARGIN_PX = 1


class BoardCamera:
    """The perception camera's frames (upright RGB, uint8) and the calibration taken when it was built.

    The calibration is the camera's nominal pose: a frame rendered after the camera was moved (domain
    randomisation) is still read through it, as a robot reads a camera that was knocked after calibration.
    """

    def __init__(self, scene: SwapCubes, width: int = 192, height: int = 192, camera: str = PERCEPTION_CAMERA):
        self.scene, self.camera, self.width, self.height = scene, camera, int(width), int(height)
        scene.sim.forward()
        self.calibration = Calibration.of_camera(scene.sim, camera, self.width, self.height)
        model = scene.sim.model
        self.robot_geoms, self.robot_sites = scene.robot_geoms, scene.robot_sites
        self.cube_geoms = {
            label: [model.geom_name2id(g) for g in scene.cube_object(label).visual_geoms] for label in scene.cube_labels
        }

    def frame(self) -> np.ndarray:
        # MuJoCo's offscreen buffer is bottom-up.
        return self.scene.sim.render(width=self.width, height=self.height, camera_name=self.camera)[::-1].copy()

    def segmentation(self) -> tuple[np.ndarray, np.ndarray]:
        """What each pixel of the frame shows (upright): its MuJoCo object type, and that object's id."""
        seg = self.scene.sim.render(width=self.width, height=self.height, camera_name=self.camera, segmentation=True)
        return seg[::-1, :, 0], seg[::-1, :, 1]

    def cube_pixels(self, labels) -> dict[str, int]:
        """How many pixels of the frame show each of the cubes ``labels`` (their visual geoms): the simulator's truth of
        what is in view, for labelling and scoring frames, never for reading them."""
        import mujoco

        kind, index = self.segmentation()
        geoms = index[kind == mujoco.mjtObj.mjOBJ_GEOM]
        return {label: int(np.isin(geoms, self.cube_geoms[label]).sum()) for label in labels}

    def robot_pixels(self) -> np.ndarray:
        """Where the robot's own body is in the frame (bool, upright), widened by `ROBOT_MARGIN_PX`: its model drawn
        at its current joints, as a real robot draws its URDF at its encoders' readings to filter itself out of what
        its camera sees. It knows nothing of the cubes."""
        import cv2
        import mujoco

        kind, index = self.segmentation()
        body = (kind == mujoco.mjtObj.mjOBJ_GEOM) & np.isin(index, self.robot_geoms)
        body |= (kind == mujoco.mjtObj.mjOBJ_SITE) & np.isin(index, self.robot_sites)
        kernel = np.ones((2 * ROBOT_MARGIN_PX + 1,) * 2, np.uint8)
        return cv2.dilate(body.astype(np.uint8), kernel) > 0


@dataclass
class Detection:
    """Each cube's cell, or why it has none."""

    cells: dict[str, Cell | None] = field(default_factory=dict)
    problems: dict[str, str] = field(default_factory=dict)

    @property
    def readable(self) -> bool:
        return not self.problems

    def why(self) -> str:
        return ", ".join(f"{reason}:{label}" for label, reason in sorted(self.problems.items()))


# HSV bands (OpenCV: hue 0-179, saturation and value 0-255) of the cubes' colours (`CUBE_RGBA`) under the scene's
# lights: saturation about 215-230, where the faint key-cell markers of the same hues reach about 115. The hues
# are about 20 (OpenCV units) or more apart, so that each keeps its band under the randomiser's hue shift. A floor
# is where a cube's blob must start, not where it ends (`SATURATION_GROW`): the randomiser's palest red renders at a
# median saturation of about 158, and a floor of 145 for all of a blob let a second red blob pass in the 3-cube arm
# scene (16 of 50 closed-loop episodes ended ambiguous about cube A).
HSV_BANDS = {
    "A": [((0, 160, 50), (10, 255, 255)), ((170, 160, 50), (179, 255, 255))],  # red wraps around hue 0
    "B": [((45, 160, 40), (78, 255, 255))],  # green
    "C": [((104, 160, 40), (126, 255, 255))],  # blue
    "D": [((20, 160, 50), (38, 255, 255))],  # yellow
    "E": [((140, 130, 40), (162, 255, 255))],  # magenta
    "F": [((82, 160, 40), (98, 255, 255))],  # cyan
}
# A cube's blob is the pixels of its band down to this much under the band's saturation floor that are connected to
# one at the floor or over it (hysteresis, as Canny's edges): a pale cube is read whole, and a faint blob of its hue
# with no pixel at the floor (a key-cell marker under a bright light) is no candidate.
SATURATION_GROW = 30


class ColorDetector:
    """Cubes segmented by colour inside the board's outline; a blob's centre mapped to a cell through the camera's
    calibration, at the height of the cube's middle (the camera sees its top and the face turned towards it).

    A cube needs one blob of at least ``min_area`` of the area its top face covers in the image: a smaller one is
    partly hidden (`OCCLUDED`); two such blobs are `AMBIGUOUS`. Pixels of the robot's own body (``robot``,
    `BoardCamera.robot_pixels`) are never a cube's: a coloured part of the arm is not taken for one, and a cube the
    arm half covers is partly hidden.
    """

    uses_robot_pixels = True

    def __init__(self, scene: SwapCubes, calibration: Calibration, min_area: float = 0.6, grow: int = SATURATION_GROW):
        self.scene, self.min_area_share, self.grow = scene, min_area, int(grow)
        self.z = scene.table_top_z + scene.cube_half_size  # where a blob's centre is mapped
        self.calibrate(calibration)

    def calibrate(self, calibration: Calibration) -> None:
        """Read the next frames through ``calibration``: the board's outline and a cube face's area in pixels."""
        import cv2

        scene = self.scene
        self.calibration = calibration
        n, top = scene.grid_size, scene.table_top_z
        half = 0.5 * scene.cell_size * (n - 1) + scene.cell_size
        centre = scene.board_centre
        corners = [centre + np.array([sx * half, sy * half]) for sx, sy in ((-1, -1), (-1, 1), (1, 1), (1, -1))]
        outline = calibration.project([[*c, top + 2 * scene.cube_half_size] for c in corners])
        self.roi = np.zeros((calibration.height, calibration.width), np.uint8)
        cv2.fillConvexPoly(self.roi, np.rint(outline).astype(np.int32), 255)
        # The top face's area in pixels at the board's centre.
        h = scene.cube_half_size
        face = calibration.project(
            [[*(centre + [dx, dy]), top + 2 * h] for dx, dy in ((-h, -h), (-h, h), (h, h), (h, -h))]
        )
        self.face_area = float(cv2.contourArea(face.astype(np.float32)))
        self.min_area = self.min_area_share * self.face_area

    def mask(self, frame: np.ndarray, label: str, robot: np.ndarray | None = None) -> np.ndarray:
        import cv2

        return self._band(cv2.cvtColor(frame, cv2.COLOR_RGB2HSV), label, robot)

    def _band(self, hsv: np.ndarray, label: str, robot: np.ndarray | None, grow: int = 0) -> np.ndarray:
        """The pixels of ``hsv`` in ``label``'s colour band (its saturation floor lowered by ``grow``), inside the
        board's outline and off the robot."""
        import cv2

        out = np.zeros(hsv.shape[:2], np.uint8)
        for (h, sat, v), hi in HSV_BANDS[label]:
            lo = (h, max(0, sat - grow), v)
            out |= cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8))
        out &= self.roi
        if robot is not None:
            out[robot] = 0
        return out

    def __call__(self, frame: np.ndarray, labels=LABELS, robot: np.ndarray | None = None) -> Detection:
        import cv2

        det = Detection()
        hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)  # once for every cube's band
        for label in labels:
            weak = self._band(hsv, label, robot, self.grow)
            n, blobs, stats, centroids = cv2.connectedComponentsWithStats(weak, connectivity=8)
            seeded = np.zeros(n, bool)
            seeded[blobs[self._band(hsv, label, robot) > 0]] = True  # blobs with a pixel at the floor
            areas = np.where(seeded[1:], stats[1:, cv2.CC_STAT_AREA], 0)
            big = [i + 1 for i in np.flatnonzero(areas >= self.min_area)]
            if len(big) > 1:
                det.problems[label] = AMBIGUOUS
            elif not big:
                det.problems[label] = OCCLUDED if areas.size and areas.max() > 0.05 * self.face_area else UNSEEN
            else:
                u, v = centroids[big[0]]
                cell = self.scene.world_to_cell(self.calibration.to_plane(u, v, self.z))
                if cell is None:
                    det.problems[label] = OFF_BOARD
                det.cells[label] = cell
        return det


@dataclass(frozen=True)
class Randomization:
    """How far `FrameRandomizer` moves each thing from its nominal value (uniform draws in +-these)."""

    light_scale: float = 0.4  # each light's diffuse intensity times 1 +- this
    light_shift: float = 0.3  # m, each light's position
    camera_shift: float = 0.005  # m, per axis
    camera_turn_deg: float = 2.0  # about a random axis
    cube_hue: float = 0.03  # of the hue circle (0.03: 11 degrees)
    cube_saturation: float = 0.2  # times 1 - U(0, this)
    cube_value: float = 0.3  # times 1 +- this (capped at 1)
    board_scale: float = 0.12  # each board shade times 1 +- this
    # Each of the robot's visual parts is painted in one cube's colour with this probability (0: the robot as built):
    # the robot's own coloured parts in view, env.perception.robot_paint (env/view=cluttered).
    robot_paint: float = 0.0


class FrameRandomizer:
    """Domain randomisation of what the perception camera sees: the lights' intensity and position, the camera's
    pose (a few mm and degrees, while the detector keeps the nominal calibration), the cubes' colours and the
    board's shades; the distractors moved, and the robot's parts painted (`Randomization.robot_paint`). `apply`
    draws one setting from ``rng``; `restore` puts every value back."""

    def __init__(self, scene: SwapCubes, spread: Randomization | None = None, camera: str = PERCEPTION_CAMERA):
        m = scene.sim.model
        self.scene, self.spread, self.model = scene, spread or Randomization(), m
        self.cam = m.camera_name2id(camera)
        self.cubes = [m.geom_name2id(g) for obj in scene.cube_objects for g in obj.visual_geoms]
        self.board = [i for i in range(m.ngeom) if (m.geom_id2name(i) or "").startswith("board_")]
        robot = scene.robot_geoms
        self.robot_parts = robot[m.geom_group[robot] == 1]  # robosuite's visual geoms (group 0: collision)
        self.nominal = {
            "light_diffuse": m.light_diffuse.copy(),
            "light_pos": m.light_pos.copy(),
            "cam_pos": m.cam_pos.copy(),
            "cam_quat": m.cam_quat.copy(),
            "geom_rgba": m.geom_rgba.copy(),
            "geom_matid": m.geom_matid.copy(),
        }

    def apply(self, rng: np.random.Generator) -> None:
        import colorsys

        from scipy.spatial.transform import Rotation

        m, s, nom = self.model, self.spread, self.nominal
        self.restore()
        scale = rng.uniform(1 - s.light_scale, 1 + s.light_scale, (m.nlight, 1))
        m.light_diffuse[:] = np.clip(nom["light_diffuse"] * scale, 0, 1)
        m.light_pos[:] = nom["light_pos"] + rng.uniform(-s.light_shift, s.light_shift, nom["light_pos"].shape)
        m.cam_pos[self.cam] = nom["cam_pos"][self.cam] + rng.uniform(-s.camera_shift, s.camera_shift, 3)
        axis = rng.normal(size=3)
        turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(rng.uniform(0, s.camera_turn_deg)))
        w, x, y, z = nom["cam_quat"][self.cam]
        turned = (turn * Rotation.from_quat([x, y, z, w])).as_quat()  # scipy: (x, y, z, w); MuJoCo: (w, x, y, z)
        m.cam_quat[self.cam] = [turned[3], *turned[:3]]
        for g in self.cubes:
            h, sat, v = colorsys.rgb_to_hsv(*nom["geom_rgba"][g][:3])
            h = (h + rng.uniform(-s.cube_hue, s.cube_hue)) % 1.0
            sat *= 1 - rng.uniform(0, s.cube_saturation)
            v = min(1.0, v * rng.uniform(1 - s.cube_value, 1 + s.cube_value))
            m.geom_rgba[g][:3] = colorsys.hsv_to_rgb(h, sat, v)
        for g in self.board:
            shade = nom["geom_rgba"][g][:3] * rng.uniform(1 - s.board_scale, 1 + s.board_scale)
            m.geom_rgba[g][:3] = np.clip(shade, 0, 1)
        if self.scene.distractors:  # boxes in the cubes' colours, off the board, somewhere new in each frame
            self.scene.place_distractors(rng)
        if s.robot_paint > 0:
            self.paint_robot(rng)
        self.scene.sim.forward()

    def paint_robot(self, rng: np.random.Generator) -> None:
        """Paint each of the robot's visual parts, with probability ``spread.robot_paint``, in one cube's colour as
        built (its material dropped, so the colour shows): a robot whose own parts a detector could take for a cube."""
        m, nominal = self.model, self.nominal["geom_rgba"]
        colours = [nominal[g][:3] for g in self.cubes]
        painted = self.robot_parts[rng.random(len(self.robot_parts)) < self.spread.robot_paint]
        for g in painted:
            m.geom_matid[g] = -1
            m.geom_rgba[g] = [*colours[int(rng.integers(len(colours)))], 1.0]

    def restore(self) -> None:
        m = self.model
        for key, value in self.nominal.items():
            getattr(m, key)[:] = value
        self.scene.sim.forward()
