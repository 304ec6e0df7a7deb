"""The MuJoCo model of the two-finger / disk task, generated from one `Task` (one source of truth).

The MJCF is rendered from a commented template whose every physical number comes from the `Task`; the
simulator settings (timestep, contact time constant, impedance, integrator, cone) are the named
constants of `models.sim_settings`, each with its unit and the reason for its value. `build_spec` parses the rendered XML
into a `mujoco.MjSpec` (a template rather than MjSpec calls because `MjSpec.to_xml` drops comments and
the checked-in XML must explain itself).

Conventions the replay relies on:
- The disk is centred at the world origin on the hinge `disk_hinge` (axis z); qpos of the hinge is φ.
- Finger i is a sphere of radius ρ on two world-aligned slide joints `fingeri_x`, `fingeri_y` whose
  `ref` equals the body's initial position, so qpos of the slides *is* the tip centre's world x, y, and
  the model's default configuration (qpos0) is the grasp of paper §4: finger 1 at (R+ρ, 0), finger 2 at
  (−(R+ρ), 0), both just touching.
- Contacts exist only through the two explicit pairs `finger1_disk`, `finger2_disk` (every geom has
  contype = conaffinity = 0), so there is no finger–finger or other contact.
- State and contacts are read by sensor name (`disk_angle`, `finger1_x_pos`, `finger1_contact`, ...).

`python -m graspgait.models.mjcf` (re)writes the checked-in `models/two_finger_disk.xml` for the default Task.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from graspgait.models import geometry, palette
from graspgait.models.files import atomic_write_text
from graspgait.models.sim_settings import (CONE, CONTACT_DAMPRATIO, CONTACT_SOLIMP, CONTACT_TIMECONST_S,  # noqa: F401
                                           IMPRATIO, INTEGRATOR, SOLVER_ITERATIONS, SOLVER_TOLERANCE, TIMESTEP_S,
                                           SimSettings)
from graspgait.models.state import FINGERS
from graspgait.models.task import Task

VISUAL_SPOKE_HALF_WIDTH_PER_RADIUS = 0.015  # the rotation mark's half-width, per disk radius
VISUAL_HALO_RADIUS_PER_DISK_RADIUS = 0.06  # translucent halo drawn round each tip, per disk radius
VISUAL_HALO_ALPHA = 0.55  # the halo is translucent so the real tip shows inside it
DISK_MASS_KG = 1.0
"""The disk's mass is irrelevant (the hinge holds its centre) but MuJoCo needs it positive."""

DISK_HALF_HEIGHT_PER_TIP_RADIUS = 2.0
"""Half-thickness of the disk cylinder in tip radii: > 1 so a tip at z = 0 always meets the side of the
cylinder, never its rim edge (the contact normal stays radial and in-plane)."""

GAP_SENSOR_CUTOFF_PER_DISK_RADIUS = 1.0
"""The distance sensors report gaps up to this many disk radii (further gaps read as the cutoff)."""

CONTACT_SENSOR_DATA = ("found", "force", "dist", "normal", "tangent")
"""Fields of each contact sensor, in MuJoCo's fixed order; sizes below."""
CONTACT_SENSOR_FIELD_SIZE = {"found": 1, "force": 3, "torque": 3, "dist": 1, "pos": 3, "normal": 3,
                             "tangent": 3, "linvel": 3, "angvel": 3}

XML_PATH = Path(__file__).with_name("two_finger_disk.xml")
SCENE_PATH = Path(__file__).with_name("scene.xml")

JOINT_NAMES = ("disk_hinge", "finger1_x", "finger1_y", "finger2_x", "finger2_y")
SLIDE_NAMES = JOINT_NAMES[1:]
"""The finger slides, in the order of the plan's inputs (u1x, u1y, u2x, u2y)."""
ACTUATOR_INPUT = {"finger1_x_act": "u1x", "finger1_y_act": "u1y", "finger2_x_act": "u2x", "finger2_y_act": "u2y"}
"""The force motor of each plan input (plan.json's `input_names`)."""
ACTUATOR_NAMES = tuple(ACTUATOR_INPUT)
"""Every actuator of the model: the four force motors (a tracking replay's controller drives them too)."""


def ctrl_columns(model: mujoco.MjModel, input_names: tuple[str, ...]) -> np.ndarray:
    """(n_motors,) for each force motor of `model` (in actuator order), by name, the column of the
    plan's u it is driven by; `motor_indices` gives the motors' actuator indices."""
    return np.array([input_names.index(ACTUATOR_INPUT[model.actuator(a).name]) for a in motor_indices(model)])


def motor_indices(model: mujoco.MjModel) -> np.ndarray:
    """Actuator indices of the four force motors, in actuator order."""
    return np.array([a for a in range(model.nu) if model.actuator(a).name in ACTUATOR_INPUT], int)


def control_matrix(model: mujoco.MjModel, u: np.ndarray) -> np.ndarray:
    """(n, nu) ctrl rows: the force motors from the plan's inputs u (n, 4) (columns u1x, u1y, u2x, u2y)."""
    from graspgait.models.state import INPUT_NAMES

    u = np.asarray(u, float)
    out = np.zeros((u.shape[0], model.nu))
    out[:, motor_indices(model)] = u[:, ctrl_columns(model, INPUT_NAMES)]
    return out


def _f(x: float) -> str:
    """A float as the shortest string that reads back to the same double."""
    s = repr(float(x))
    return s[:-2] if s.endswith(".0") else s


_CONE_COMMENT = {
    "elliptic": ("       elliptic cone: |F_t| <= mu F_n exactly as in the planner's friction constraint.\n"
                 "       impratio {impratio}: friction stiffer than the normal direction, suppresses tangential creep "
                 "(slip).\n"),
    "pyramidal": ("       pyramidal cone: |F_t| <= mu F_n along each tangent axis, mu F_n / sqrt(2) on the diagonals.\n"
                  "       impratio {impratio}: a pyramid's edges carry the normal force too, so a ratio > 1 would stiffen\n"
                  "       the normal contact and the fingers chatter (models/sim_settings.py).\n"),
}
"""The option comment of each friction cone (the model explains its own settings)."""

_TEMPLATE = """\
<!-- Two point-mass fingers rotating a disk about its axis in a horizontal plane
     (Zefran & Kumar, "A variational calculus framework for motion planning", section 4).
     GENERATED by `python -m graspgait.models.mjcf` from models.task.Task(); do not edit by hand.
     Units SI. Physical numbers come from the Task; simulator settings from models/sim_settings.py constants. -->
<mujoco model="two_finger_disk">
  <compiler angle="radian" autolimits="true"/>

  <!-- timestep {timestep} s resolves the {timeconst} s contact time constant (>= 2 steps); a stiffer contact leaves
       less stored penetration to push a lifting finger off late and too fast.
       gravity 0: the motion is planar and horizontal; gravity would act only along the hinge axis.
       {integrator}: stable with stiff contacts, cost of Euler for this model.
{cone_comment}       tolerance {tolerance}: tight Newton convergence so replays are reproducible to round-off. -->
  <option timestep="{timestep}" gravity="0 0 0" integrator="{integrator}" cone="{cone}" impratio="{impratio}"
          iterations="{iterations}" tolerance="{tolerance}"/>

  <default>
    <default class="two_finger_disk">
      <!-- No geom collides on its own: the only contacts are the explicit finger-disk pairs below. -->
      <geom contype="0" conaffinity="0"/>
      <default class="disk">
        <geom type="cylinder" rgba="{c_disk}"/>
      </default>
      <default class="finger">
        <geom type="sphere" size="{tip_radius}"/>
        <!-- Frictionless, undamped slides: the only forces on a finger are u_i and the contact. -->
        <joint type="slide" damping="0" armature="0" frictionloss="0"/>
        <!-- Force actuators: ctrl is the planner's u_i in N (gear 1), never clipped; in open loop the plan's
             forces, in a tracking replay the controller's command (the bench gives each motor a first-order
             lag by name, validate/bench.py). -->
        <motor gear="1" ctrllimited="false"/>
      </default>
      <default class="finger_disk_contact">
        <!-- condim 3: normal + 2 tangential friction. Torsional/rolling friction (condim 4/6) would act
             about the radial normal or resist rolling; the tips only translate and the disk only turns
             about z, so neither can arise. friction = mu of the Task (tangential; spin/roll unused).
             solref = (time constant {timeconst} s, damping ratio {dampratio}): stiff, over-damped contact
             (the default 0.02 s lets the replay drift ~0.25 deg and delays lift-off; critical damping
             still rebounds a landing finger with restitution ~0.14).
             solimp = MuJoCo's default impedance (dmin {dmin}): a stiffer one (d -> 1) lets a tip sliding round
             the rim lift off, because the contact ignores the centripetal acceleration (see models/sim_settings.py). -->
        <pair condim="3" friction="{mu} {mu} 0 0 0" solref="{timeconst} {dampratio}" solimp="{solimp}"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="disk" childclass="two_finger_disk">
      <!-- The disk turns about the world z axis through the origin; qpos of disk_hinge is phi. -->
      <joint name="disk_hinge" type="hinge" axis="0 0 1" damping="0" armature="0" frictionloss="0"/>
      <!-- Inertia set explicitly (not from geom density): Izz = Task.disk_inertia_kgm2; the mass and the
           x/y moments are irrelevant on a fixed hinge but must be positive (Ixx = Iyy = Izz/2). -->
      <inertial pos="0 0 0" mass="{disk_mass}" diaginertia="{disk_ixx} {disk_ixx} {disk_inertia}"/>
      <!-- Contact surface: a thin cylinder of radius R, thicker than the tip so the tip meets its side. -->
      <geom name="disk" class="disk" size="{disk_radius} {disk_half_height}"/>
      <site name="disk_rim_marker" pos="{disk_radius} 0 0" size="{marker_size}" rgba="{c_mark}"/>
      <!-- Visual only (class default: no collisions; the explicit inertial above fixes the mass): a spoke
           from the axis to the rim at phi = 0, so the disk's rotation can be seen. -->
      <geom name="disk_spoke" type="box" pos="{spoke_x} 0 {disk_half_height}" size="{spoke_x} {spoke_w} {spoke_w}"
            rgba="{c_mark}"/>
    </body>

    <!-- Finger i: the slides' ref equals the body position, so slide qpos = world x, y of the tip centre
         and qpos0 is the grasp of paper section 4 (both tips at r = R + rho, just touching). -->
    <body name="finger1" pos="{r0} 0 0" childclass="two_finger_disk">
      <joint name="finger1_x" class="finger" axis="1 0 0" ref="{r0}"/>
      <joint name="finger1_y" class="finger" axis="0 1 0" ref="0"/>
      <!-- Point mass m1 of the Task (inertia of a solid sphere; unused, the tip only translates). -->
      <inertial pos="0 0 0" mass="{m1}" diaginertia="{i1} {i1} {i1}"/>
      <geom name="finger1_tip" class="finger" rgba="{c_f1}"/>
      <!-- Visual only: a translucent halo so the {tip_radius} m tip can be seen at the scene's scale. -->
      <geom name="finger1_halo" type="sphere" size="{halo_radius}" rgba="{c_f1_halo}"/>
      <site name="finger1_tip_site" size="{marker_size}"/>
    </body>
    <body name="finger2" pos="-{r0} 0 0" childclass="two_finger_disk">
      <joint name="finger2_x" class="finger" axis="1 0 0" ref="-{r0}"/>
      <joint name="finger2_y" class="finger" axis="0 1 0" ref="0"/>
      <!-- Point mass m2 of the Task. -->
      <inertial pos="0 0 0" mass="{m2}" diaginertia="{i2} {i2} {i2}"/>
      <geom name="finger2_tip" class="finger" rgba="{c_f2}"/>
      <!-- Visual only: a translucent halo so the {tip_radius} m tip can be seen at the scene's scale. -->
      <geom name="finger2_halo" type="sphere" size="{halo_radius}" rgba="{c_f2_halo}"/>
      <site name="finger2_tip_site" size="{marker_size}"/>
    </body>
  </worldbody>

  <contact>
    <pair name="finger1_disk" class="finger_disk_contact" geom1="finger1_tip" geom2="disk"/>
    <pair name="finger2_disk" class="finger_disk_contact" geom1="finger2_tip" geom2="disk"/>
  </contact>

  <actuator>
    <!-- u1x, u1y, u2x, u2y of the plan, in this order (world-frame driving forces, N). -->
    <motor name="finger1_x_act" class="finger" joint="finger1_x"/>
    <motor name="finger1_y_act" class="finger" joint="finger1_y"/>
    <motor name="finger2_x_act" class="finger" joint="finger2_x"/>
    <motor name="finger2_y_act" class="finger" joint="finger2_y"/>
  </actuator>

  <sensor>
    <jointpos name="disk_angle" joint="disk_hinge"/>
    <jointvel name="disk_rate" joint="disk_hinge"/>
    <jointpos name="finger1_x_pos" joint="finger1_x"/>
    <jointpos name="finger1_y_pos" joint="finger1_y"/>
    <jointvel name="finger1_x_vel" joint="finger1_x"/>
    <jointvel name="finger1_y_vel" joint="finger1_y"/>
    <jointpos name="finger2_x_pos" joint="finger2_x"/>
    <jointpos name="finger2_y_pos" joint="finger2_y"/>
    <jointvel name="finger2_x_vel" joint="finger2_x"/>
    <jointvel name="finger2_y_vel" joint="finger2_y"/>
    <!-- The tip-disk contact (at most one for a sphere on a cylinder side), geom1 = tip, geom2 = disk:
         the normal points from the tip into the disk and the force is the one the FINGER exerts on the
         DISK, in the contact frame (normal, tangent, normal x tangent). dist < 0 is the penetration;
         linvel is the disk's velocity relative to the tip at the contact point (slip = its tangential part).
         reduce="mindist" makes the slot choice deterministic. -->
    <contact name="finger1_contact" geom1="finger1_tip" geom2="disk" num="1" reduce="mindist"
             data="{contact_data}"/>
    <contact name="finger2_contact" geom1="finger2_tip" geom2="disk" num="1" reduce="mindist"
             data="{contact_data}"/>
    <!-- Signed surface gap tip-disk (negative = penetration), reported up to the cutoff. -->
    <distance name="finger1_gap" geom1="finger1_tip" geom2="disk" cutoff="{gap_cutoff}"/>
    <distance name="finger2_gap" geom1="finger2_tip" geom2="disk" cutoff="{gap_cutoff}"/>
  </sensor>
</mujoco>
"""

SCENE_FRAME_WIDTH_PX, SCENE_FRAME_HEIGHT_PX = 1920, 1080
"""Offscreen framebuffer of the scene (`<visual><global offwidth/offheight>`): 1080p renders fit."""

SCENE_CAMERA_ELEVATION_DEG = -62.0
"""The free and the fixed overview camera look down at 62°: steep enough that the whole plane of motion
(disk, both cones) is seen with little foreshortening, oblique enough that the disk reads as a solid
body with the fingers on its rim."""

SCENE_CAMERA_AZIMUTH_DEG = 90.0
"""Azimuth of the free camera: looking along +y, so world +x (finger 1's cone) is to the right of the
picture as in the top views of Rerun and Foxglove."""

SCENE_FOVY_DEG = 45.0

SCENE_EXTENT_PER_CONTENT_RADIUS = 1.45
"""statistic/extent over the radius of what must be seen (the drawn cones). MuJoCo's free camera starts
1.5 extents from statistic/center; a 45° field of view then spans ±0.41 × that distance vertically, so
1.45 shows ±0.9 content radii vertically (±1.0 across the depth, foreshortened at 62°) and ±1.6
across a 16:9 picture: the whole of both cones, in a 16:9 or a 4:3 window (looked at in offscreen renders)."""

CONE_SLAB_HALF_THICKNESS_PER_DISK_RADIUS = 0.001
"""Half-thickness of the filled workspace-cone slabs: thin, below the disk's top face."""

CONE_EDGE_RADIUS_PER_DISK_RADIUS = 0.004
"""Radius of the capsules that draw a workspace cone's two edges."""

_SCENE = """\
<!-- Viewer scene for the two-finger / disk model (mujoco_menagerie style): lights, floor, cameras and the
     workspace cones, all visual only. The physics lives in {model_file}; nothing here collides, has
     mass or is attached to a moving body, so the simulation of this scene equals that of the model.
     GENERATED by `python -m graspgait.models.mjcf` (or written beside a run as scene.xml); do not edit.
     View: python -m mujoco.viewer --mjcf=scene.xml -->
<mujoco model="two_finger_disk scene">
  <include file="{model_file}"/>

  <!-- The free camera looks at statistic/center from 1.5 x extent: extent = the drawn cones' radius. -->
  <statistic center="0 0 0" extent="{extent}"/>

  <visual>
    <!-- Moderate light (headlight + one key light add to < 1) keeps the palette's colours unsaturated. -->
    <headlight diffuse="0.3 0.3 0.3" ambient="0.35 0.35 0.35" specular="0 0 0"/>
    <!-- offwidth/offheight: the offscreen buffer holds a {width}x{height} render (mujoco.Renderer, video). -->
    <global azimuth="{azimuth}" elevation="{elevation}" fovy="{fovy}" offwidth="{width}" offheight="{height}"/>
    <!-- numslices 96: the disk's cylinder renders round (the default 28 shows its facets at this size). -->
    <quality shadowsize="4096" numslices="96"/>
    <map znear="0.01"/>
  </visual>

  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="{floor1}" rgb2="{floor2}" width="512" height="512"
             mark="edge" markrgb="{floor_mark}"/>
    <material name="floor" texture="floor" texrepeat="{texrepeat} {texrepeat}" texuniform="true" reflectance="0"/>
{cone_meshes}
  </asset>

  <default>
    <default class="visual_only">
      <!-- group 2 (visuals); no contacts, no mass: the cones are static world geoms. -->
      <geom contype="0" conaffinity="0" group="2" mass="0"/>
    </default>
  </default>

  <worldbody>
    <light name="key" pos="{key_x} {key_y} {key_z}" dir="{key_dx} {key_dy} {key_dz}" directional="true"
           diffuse="0.35 0.35 0.35" specular="0.05 0.05 0.05" castshadow="false"/>
    <!-- The floor sits below the disk; the motion is horizontal. -->
    <geom name="floor" class="visual_only" type="plane" size="0 0 0.05" pos="0 0 {floor_z}" material="floor"/>
    <!-- Workspace cones (half-angle alpha = {alpha_deg} deg about theta = 0 and theta = pi), drawn {cone_r} m
         from the axis: translucent slabs in each finger's colour, and their two edges. -->
{cone_geoms}
    <camera name="overview" pos="{cam_x} {cam_y} {cam_z}" xyaxes="1 0 0 0 {cam_yy} {cam_yz}" fovy="{fovy}"/>
    <camera name="top_down" pos="0 0 {top_z}" xyaxes="1 0 0 0 1 0" fovy="{fovy}"/>
  </worldbody>
</mujoco>
"""


def _scene_cones(task: Task) -> tuple[str, str]:
    """The cone meshes (asset) and geoms (worldbody) of the scene, from models.geometry."""
    R = task.disk_radius_m
    half = CONE_SLAB_HALF_THICKNESS_PER_DISK_RADIUS * R
    z0 = -DISK_HALF_HEIGHT_PER_TIP_RADIUS * task.tip_radius_m - 2 * half  # just below the disk's top
    meshes, geoms = [], []
    for i in FINGERS:
        arc = geometry.cone_outline_xy(task, i)[1:-1]
        top = [(0.0, 0.0)] + [tuple(p) for p in arc]
        verts = [(x, y, z0 + half) for x, y in top] + [(x, y, z0 - half) for x, y in top]
        n = len(top)
        faces = []
        for k in range(1, n - 1):  # fan on top and bottom, then the side walls
            faces += [(0, k, k + 1), (n, n + k + 1, n + k)]
        for k in range(n):
            a, b = k, (k + 1) % n
            faces += [(a, b, n + b), (a, n + b, n + a)]
        vtx = "  ".join(" ".join(_f(round(c, 6)) for c in v) for v in verts)
        fc = "  ".join(" ".join(str(j) for j in f) for f in faces)
        meshes.append(f'    <mesh name="finger{i}_workspace" inertia="shell"\n'
                      f'          vertex="{vtx}"\n          face="{fc}"/>')
        fill = palette.mjcf_rgba(palette.with_alpha(palette.FINGER[i], palette.WORKSPACE_ALPHA))
        edge = palette.mjcf_rgba(palette.with_alpha(palette.FINGER[i], palette.EDGE_ALPHA))
        geoms.append(f'    <geom name="finger{i}_workspace" class="visual_only" type="mesh" mesh="finger{i}_workspace" '
                     f'rgba="{fill}"/>')
        for k, ((x0, y0), (x1, y1)) in enumerate(geometry.cone_edges_xy(task, i), start=1):
            geoms.append(f'    <geom name="finger{i}_workspace_edge{k}" class="visual_only" type="capsule" '
                         f'size="{_f(CONE_EDGE_RADIUS_PER_DISK_RADIUS * R)}" '
                         f'fromto="{_f(round(x0, 6))} {_f(round(y0, 6))} {_f(z0)} {_f(round(x1, 6))} {_f(round(y1, 6))} {_f(z0)}" '
                         f'rgba="{edge}"/>')
    return "\n".join(meshes), "\n".join(geoms)


def _check_representable(task: Task) -> None:
    if task.tip_radius_m <= 0:
        raise ValueError(
            f"tip_radius_m={task.tip_radius_m!r} cannot be a MuJoCo sphere (its radius must be > 0); "
            f"use a small tip radius such as 0.001 m to approximate the paper's point fingers")


def model_xml(task: Task = Task(), settings: SimSettings | None = None) -> str:
    """The MJCF text (with comments) of the two-finger / disk model for `task` under `settings`
    (default `SimSettings()`, the checked-in model's).

    Raises:
        ValueError: the task cannot be represented (tip_radius_m = 0 is not a valid sphere).
    """
    _check_representable(task)
    st = settings or SimSettings()
    R, rho = task.disk_radius_m, task.tip_radius_m
    m1, m2 = task.finger_mass_kg
    dmin = st.contact_solimp[0]
    return _TEMPLATE.format(
        cone_comment=_CONE_COMMENT[st.cone].format(impratio=_f(st.impratio)), timestep=_f(st.timestep_s), timeconst=_f(st.contact_timeconst_s), dampratio=_f(st.contact_dampratio),
        integrator=st.integrator, cone=st.cone, impratio=_f(st.impratio), iterations=st.solver_iterations,
        tolerance=_f(st.solver_tolerance), dmin=_f(dmin),
        solimp=" ".join(_f(v) for v in st.contact_solimp),
        tip_radius=_f(rho), mu=_f(task.friction_coefficient),
        disk_mass=_f(DISK_MASS_KG), disk_inertia=_f(task.disk_inertia_kgm2),
        disk_ixx=_f(task.disk_inertia_kgm2 / 2), disk_radius=_f(R),
        disk_half_height=_f(DISK_HALF_HEIGHT_PER_TIP_RADIUS * rho), marker_size=_f(rho / 2),
        spoke_x=_f(R / 2), spoke_w=_f(VISUAL_SPOKE_HALF_WIDTH_PER_RADIUS * R),
        halo_radius=_f(VISUAL_HALO_RADIUS_PER_DISK_RADIUS * R),
        r0=_f(task.contact_radius_m), m1=_f(m1), m2=_f(m2),
        i1=_f(0.4 * m1 * rho**2), i2=_f(0.4 * m2 * rho**2),
        c_disk=palette.mjcf_rgba(palette.DISK), c_mark=palette.mjcf_rgba(palette.DISK_MARK),
        c_f1=palette.mjcf_rgba(palette.FINGER[1]), c_f2=palette.mjcf_rgba(palette.FINGER[2]),
        c_f1_halo=palette.mjcf_rgba(palette.with_alpha(palette.FINGER[1], VISUAL_HALO_ALPHA)),
        c_f2_halo=palette.mjcf_rgba(palette.with_alpha(palette.FINGER[2], VISUAL_HALO_ALPHA)),
        contact_data=" ".join(CONTACT_SENSOR_DATA), gap_cutoff=_f(GAP_SENSOR_CUTOFF_PER_DISK_RADIUS * R),
    )


def scene_xml(task: Task = Task(), model_file: str = XML_PATH.name) -> str:
    """The viewer scene of `task`: includes `model_file` (the model of the same task) and adds lights, a
    floor, cameras that frame disk, fingers and cones, the workspace cones (visual only) and a 1080p
    offscreen buffer."""
    R = task.disk_radius_m
    content_r = geometry.cone_draw_radius_m(task)
    extent = SCENE_EXTENT_PER_CONTENT_RADIUS * content_r
    # the fixed overview camera: where the free camera starts (1.5 extents from the centre)
    dist = 1.5 * extent
    el = math.radians(-SCENE_CAMERA_ELEVATION_DEG)
    cone_meshes, cone_geoms = _scene_cones(task)
    floor_z = -DISK_HALF_HEIGHT_PER_TIP_RADIUS * task.tip_radius_m - 0.05 * R
    c1, c2, mark = palette.BACKGROUND, palette.lighter(palette.NEUTRAL, 0.87), palette.lighter(palette.LIMIT, 0.4)
    return _SCENE.format(
        model_file=model_file, extent=_f(round(extent, 4)), width=SCENE_FRAME_WIDTH_PX, height=SCENE_FRAME_HEIGHT_PX,
        azimuth=_f(SCENE_CAMERA_AZIMUTH_DEG), elevation=_f(SCENE_CAMERA_ELEVATION_DEG), fovy=_f(SCENE_FOVY_DEG),
        floor1=" ".join(f"{c:.3g}" for c in c1[:3]), floor2=" ".join(f"{c:.3g}" for c in c2[:3]),
        floor_mark=" ".join(f"{c:.3g}" for c in mark[:3]), texrepeat=_f(round(1.5 / R, 4)),
        cone_meshes=cone_meshes, cone_geoms=cone_geoms, floor_z=_f(round(floor_z, 6)),
        alpha_deg=f"{math.degrees(task.workspace_half_angle_rad):g}", cone_r=f"{content_r:.3g}",
        key_x=_f(-1.5 * R), key_y=_f(-2.0 * R), key_z=_f(4.0 * R), key_dx="1.5", key_dy="2", key_dz="-4",
        cam_x="0", cam_y=_f(round(-dist * math.cos(el), 4)), cam_z=_f(round(dist * math.sin(el), 4)),
        cam_yy=_f(round(math.sin(el), 4)), cam_yz=_f(round(math.cos(el), 4)),
        top_z=_f(round(content_r / math.tan(math.radians(SCENE_FOVY_DEG) / 2) * 1.1, 4)),
    )


def build_spec(task: Task = Task(), settings: SimSettings | None = None) -> mujoco.MjSpec:
    """An editable `mujoco.MjSpec` of the model for `task` (parsed from `model_xml(task, settings)`)."""
    return mujoco.MjSpec.from_string(model_xml(task, settings))


def compile_model(task: Task = Task(), settings: SimSettings | None = None) -> mujoco.MjModel:
    """The compiled `mujoco.MjModel` for `task` under `settings` (default `SimSettings()`)."""
    return build_spec(task, settings).compile()


def sensor_slice(model: mujoco.MjModel, name: str) -> slice:
    """The rows of sensordata that hold the sensor `name`."""
    s = model.sensor(name)
    return slice(int(s.adr[0]), int(s.adr[0] + s.dim[0]))


def contact_sensor_layout() -> dict[str, slice]:
    """Offsets of each field inside one contact sensor's block of sensordata."""
    out, k = {}, 0
    for name in CONTACT_SENSOR_DATA:
        n = CONTACT_SENSOR_FIELD_SIZE[name]
        out[name] = slice(k, k + n)
        k += n
    return out


def write_model_files(task: Task = Task()) -> list[Path]:
    """(Re)write the checked-in models/two_finger_disk.xml (for `task`) and models/scene.xml."""
    atomic_write_text(XML_PATH, model_xml(task))
    atomic_write_text(SCENE_PATH, scene_xml(task))
    return [XML_PATH, SCENE_PATH]


MODEL_FILE_NAME, SCENE_FILE_NAME = "model.xml", "scene.xml"


def write_task_model_files(task: Task, out_dir: str | Path,
                           settings: SimSettings | None = None) -> tuple[Path, Path]:
    """Write `task`'s own model (model.xml, under the replay's `settings`; default `SimSettings()`) and
    viewer scene (scene.xml, which includes it) into `out_dir`.

    Returns:
        (model path, scene path).
    """
    out = Path(out_dir)
    model_path, scene_path = out / MODEL_FILE_NAME, out / SCENE_FILE_NAME
    atomic_write_text(model_path, model_xml(task, settings))
    atomic_write_text(scene_path, scene_xml(task, model_file=MODEL_FILE_NAME))
    return model_path, scene_path


def compile_scene(task: Task = Task()) -> mujoco.MjModel:
    """The compiled viewer scene of `task` (model + visuals), without writing files."""
    spec = mujoco.MjSpec.from_string(scene_xml(task, model_file=MODEL_FILE_NAME),
                                     include={MODEL_FILE_NAME: model_xml(task).encode()})
    return spec.compile()


if __name__ == "__main__":
    for p in write_model_files():
        print(p)
