"""MJCF of the simulated prosthesis: a compliant user-driven forearm, a Hannes-like wrist and hand.

Kinematic chain (world z up; in the forearm frame x points from elbow to hand):

    user (slide x, y, z + yaw + pitch; force-limited position servos, gravity compensated)
      -> wrist_PS  hinge about the forearm axis, + = pronation (palm turns from facing +y to -z)
      -> wrist_FE  hinge, - = flexion (towards the palm)
      -> palm      palm camera at its centre, looking out of the palm; 4 fingers at the distal
                   edge and an opposing thumb at the proximal edge, all driven by ONE tendon

The hand's single motor pulls a fixed tendon that sums every finger joint: a position servo on
the tendon length closes the fingers together, and when one is blocked by the object the others
keep closing (the differential, adaptive behaviour of the Hannes mechanism; a rigid coupling
would stall). The hand encoder reads the tendon length, so it stops short of the reference when
the hand holds something, as the real one does. The forearm is compliant on purpose: a rigid
(mocap) arm crushes objects instead of grasping them.
"""

from __future__ import annotations

import math

from ..device import (
    CAMERA,
    HAND_UNITS_PER_S,
    WRIST_FE_DEG_AT_0,
    WRIST_FE_DEG_AT_100,
    WRIST_PS_RANGE_DEG,
)

PALM_HALF = (0.045, 0.015, 0.0425)  # half-sizes: distal (x), thickness (y), width (z)
PALM_OFFSET = 0.045  # wrist F/E axis to palm centre, m
FINGER_Z = (-0.032, -0.011, 0.011, 0.032)  # finger positions across the palm width
FINGER_RADIUS = 0.0085
PHALANX = (0.05, 0.04)  # proximal, distal phalanx lengths of a finger
THUMB_PHALANX = (0.045, 0.035)
THUMB_OPEN_DEG = 30.0  # the open thumb's lean out of the palm plane
FINGER_OPEN_DEG = 15.0  # the open fingers' curl: a relaxed hand, as the Hannes rest pose
JOINT_CLOSED_RAD = math.radians(95.0)  # each hand joint's flexion when the hand is fully closed
#: Tendon coefficient of each hand joint: the thumb's joints get three times the torque of a
#: finger joint, so the thumb holds its own against four fingers instead of being pushed away.
TENDON_COEF = {
    **{f"finger{i}_{j}": 1.0 for i in range(len(FINGER_Z)) for j in ("mcp", "pip")},
    "thumb_mcp": 3.0,
    "thumb_pip": 3.0,
}
#: Tendon length (weighted sum of hand joint angles) at 100 hand units.
TENDON_CLOSED = sum(TENDON_COEF.values()) * JOINT_CLOSED_RAD
#: The hand motor's tendon force limit: the thumb's tip pushes with about 18 N, each finger's
#: with about 6 N (a prosthesis, not a vice; twice this wedged objects against the shelf panel
#: hard enough to shoot them out at 2 m/s).
HAND_FORCE = 0.3
#: The motor's speed limit, as damping on the tendon: at its force limit the hand closes no
#: faster than 1.5x its nominal speed (HAND_UNITS_PER_S), as a geared motor that was blocked and
#: is let go accelerates to its no-load speed; without it, fingers released from an object
#: snapped shut at 3-4x that speed and flicked thin objects (the screwdriver) out at 2.4 m/s.
HAND_TENDON_DAMPING = HAND_FORCE / (1.5 * HAND_UNITS_PER_S / 100.0 * TENDON_CLOSED)
#: The user's servo gains and force limits: compliant enough not to crush, strong enough to lift.
USER_KP, USER_FORCE = 800.0, 60.0
USER_ROT_KP, USER_TORQUE = 150.0, 15.0

#: Contact parameters shared by the hand, the scenes and the objects (1 ms timestep, elliptic
#: cones, impratio 10). The time constant is the smallest MuJoCo allows at this timestep (2
#: steps): contacts as stiff as they can be, so that a hand pressed into an object by the user's
#: arm, or an object squeezed against the table, sinks in by a millimetre or two, not by the
#: 5-9 mm that a softer contact let through (and that flagged a quarter of the trials invalid).
#: Overdamped (damping ratio 2): a stiff, critically damped contact kicked a light object (the
#: foam brick, a cup) to 2.5 m/s for a millisecond when a closing finger first touched it.
CONTACT_CONDIM = 4
CONTACT_FRICTION = (1.0, 0.02, 0.001)  # sliding, torsional, rolling
CONTACT_SOLREF = (0.002, 2.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.001)
CONTACT = (
    f'condim="{CONTACT_CONDIM}" friction="{" ".join(map(str, CONTACT_FRICTION))}" '
    f'solref="{" ".join(map(str, CONTACT_SOLREF))}" solimp="{" ".join(map(str, CONTACT_SOLIMP))}"'
)


def _camera_xml() -> str:
    """The palm camera with the real camera's intrinsics at its raw resolution."""
    c = CAMERA
    # MuJoCo's principal pixel is the offset of the image centre from the principal point
    # (measured: a positive value moves the projection of a point towards -u and -v).
    return (
        f'<camera name="palm_camera" pos="0 {PALM_HALF[1] + 0.0005:.4f} 0" '
        f'xyaxes="0 0 -1 1 0 0" resolution="{c.raw_width} {c.raw_height}" '
        f'focalpixel="{c.fx} {c.fy}" '
        f'principalpixel="{c.raw_width / 2 - c.cx:.2f} {c.raw_height / 2 - c.cy:.2f}" '
        f'sensorsize="{c.raw_width * 3e-6:.6f} {c.raw_height * 3e-6:.6f}"/>'
    )


def _finger_xml(name: str, pos: str, axis: str, direction: int, lengths, quat="1 0 0 0") -> str:
    """A two-phalanx finger pointing along `direction` * x, flexing towards the palm side."""
    proximal, distal = lengths
    sign = direction
    return f"""
        <body name="{name}_1" pos="{pos}" quat="{quat}">
          <joint name="{name}_mcp" class="hand_joint" axis="{axis}"/>
          <geom name="{name}_p1" class="finger" fromto="0 0 0 {sign * proximal} 0 0"/>
          <body name="{name}_2" pos="{sign * proximal} 0 0">
            <joint name="{name}_pip" class="hand_joint" axis="{axis}"/>
            <geom name="{name}_p2" class="finger" fromto="0 0 0 {sign * distal} 0 0"/>
          </body>
        </body>"""


def _fingers_xml() -> str:
    """The four fingers along the palm's edge, open (curled by FINGER_OPEN_DEG)."""
    curl = math.radians(FINGER_OPEN_DEG) / 2
    return "".join(
        _finger_xml(
            f"finger{i}",
            f"{PALM_HALF[0]} 0.004 {z}",
            "0 0 1",
            +1,
            PHALANX,
            quat=f"{math.cos(curl):.6f} 0 0 {math.sin(curl):.6f}",
        )
        for i, z in enumerate(FINGER_Z)
    )


def _thumb_xml() -> str:
    """The open thumb leans out of the palm, so that it clears the wrist and the object under the
    palm, and sweeps under the object as it closes."""
    half = math.radians(THUMB_OPEN_DEG) / 2
    return _finger_xml(
        "thumb",
        f"{-PALM_HALF[0]} 0.004 0",
        "0 0 -1",
        -1,
        THUMB_PHALANX,
        quat=f"{math.cos(half):.6f} 0 0 {-math.sin(half):.6f}",
    )


def prosthesis_xml() -> str:
    """The forearm, wrist and hand as an MJCF document to build scenes on."""
    fe_lo, fe_hi = WRIST_FE_DEG_AT_0, WRIST_FE_DEG_AT_100
    ps_lo, ps_hi = WRIST_PS_RANGE_DEG
    tendon = "".join(f'<joint joint="{j}" coef="{c}"/>' for j, c in TENDON_COEF.items())
    return f"""
<mujoco model="hannes_prosthesis">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.001" cone="elliptic" impratio="10" integrator="implicitfast"/>
  <default>
    <geom {CONTACT}/>
    <default class="hand_joint">
      <joint range="0 {math.degrees(JOINT_CLOSED_RAD)}" damping="0.01" armature="0.0005"
             stiffness="0.002" springref="0"/>
    </default>
    <default class="finger">
      <geom type="capsule" size="{FINGER_RADIUS}" rgba="0.15 0.15 0.17 1" mass="0.015"/>
    </default>
    <default class="shell">
      <geom rgba="0.2 0.2 0.22 1"/>
    </default>
  </default>
  <worldbody>
    <body name="user" gravcomp="1">
      <joint name="user_x" type="slide" axis="1 0 0" damping="60"/>
      <joint name="user_y" type="slide" axis="0 1 0" damping="60"/>
      <joint name="user_z" type="slide" axis="0 0 1" damping="60"/>
      <joint name="user_yaw" type="hinge" axis="0 0 1" damping="4"/>
      <joint name="user_pitch" type="hinge" axis="0 1 0" damping="4"/>
      <geom name="forearm" class="shell" type="capsule" fromto="-0.27 0 0 -0.035 0 0"
            size="0.036" mass="0.6" rgba="0.85 0.72 0.6 1" contype="0" conaffinity="0"/>
      <body name="wrist_ps" gravcomp="1">
        <joint name="wrist_PS" type="hinge" axis="-1 0 0" range="{ps_lo} {ps_hi}"
               damping="0.5" armature="0.01"/>
        <geom name="wrist_shell" class="shell" type="cylinder" fromto="-0.035 0 0 -0.005 0 0"
              size="0.032" mass="0.2"/>
        <body name="wrist_fe" gravcomp="1">
          <joint name="wrist_FE" type="hinge" axis="0 0 -1" range="{fe_lo} {fe_hi}"
                 damping="0.5" armature="0.01"/>
          <geom name="wrist_knuckle" class="shell" type="sphere" size="0.02" mass="0.05"
                contype="0" conaffinity="0"/>
          <body name="palm" pos="{PALM_OFFSET} 0 0" gravcomp="1">
            <geom name="palm" class="shell" type="box"
                  size="{PALM_HALF[0]} {PALM_HALF[1]} {PALM_HALF[2]}" mass="0.25"/>
            <geom name="palm_pad" type="box" pos="0 {PALM_HALF[1] - 0.002} 0"
                  size="{PALM_HALF[0] - 0.004} 0.003 {PALM_HALF[2] - 0.004}"
                  rgba="0.3 0.3 0.32 1" mass="0.01"/>
            {_camera_xml()}
            {_fingers_xml()}
            {_thumb_xml()}
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="hand_tendon" damping="{HAND_TENDON_DAMPING:.5f}">{tendon}</fixed>
  </tendon>
  <actuator>
    <position name="user_x" joint="user_x" kp="{USER_KP}" forcerange="-{USER_FORCE} {USER_FORCE}"/>
    <position name="user_y" joint="user_y" kp="{USER_KP}" forcerange="-{USER_FORCE} {USER_FORCE}"/>
    <position name="user_z" joint="user_z" kp="{USER_KP}" forcerange="-{USER_FORCE} {USER_FORCE}"/>
    <position name="user_yaw" joint="user_yaw" kp="{USER_ROT_KP}"
              forcerange="-{USER_TORQUE} {USER_TORQUE}"/>
    <position name="user_pitch" joint="user_pitch" kp="{USER_ROT_KP}"
              forcerange="-{USER_TORQUE} {USER_TORQUE}"/>
    <position name="wrist_PS" joint="wrist_PS" kp="40" forcerange="-6 6"/>
    <position name="wrist_FE" joint="wrist_FE" kp="40" forcerange="-6 6"/>
    <position name="hand" tendon="hand_tendon" kp="4" forcerange="-{HAND_FORCE} {HAND_FORCE}"
              ctrlrange="0 {TENDON_CLOSED:.4f}"/>
  </actuator>
  <contact>
    <exclude body1="palm" body2="finger0_1"/>
    <exclude body1="palm" body2="finger1_1"/>
    <exclude body1="palm" body2="finger2_1"/>
    <exclude body1="palm" body2="finger3_1"/>
    <exclude body1="palm" body2="thumb_1"/>
    <exclude body1="wrist_ps" body2="thumb_1"/>
    <exclude body1="wrist_ps" body2="thumb_2"/>
  </contact>
</mujoco>
"""
