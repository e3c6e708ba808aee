"""The MuJoCo world of one 3v3 game, generated as MJCF from `sim.spec`.

Names other tools rely on: bodies ``drone0`` ... ``drone5`` and ``ball``; geoms ``racket{i}``,
``drone{i}_frame``, ``ball``, ``net``, ``ground``; actuators ``drone{i}_rotor{k}``; sites
``drone{i}_rotor{k}``. Team 0 (drones 0, 1, 2: FirstPass, SecPass, Att) owns x > 0.

Collisions are explicit contact pairs only (every geom has contype = conaffinity = 0), so that
each pair carries its own calibrated parameters and nothing else is ever tested.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from sim.paths import writing
from sim.spec import ROTORS, WorldSpec

TEAM_RGBA = ("0.85 0.25 0.2 1", "0.2 0.4 0.85 1")


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.atleast_1d(values))


def build_mjcf(spec: WorldSpec | None = None) -> str:
    """MJCF XML of the world; `mujoco.MjModel.from_xml_string` loads it."""
    spec = spec or WorldSpec()
    court, ball, drone, contact, physics = spec.court, spec.ball, spec.drone, spec.contact, spec.physics
    root = ET.Element("mujoco", model="hcsp_volleyball_3v3")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true", inertiafromgeom="false")
    ET.SubElement(
        root,
        "option",
        timestep=_fmt(physics.dt),
        gravity=_fmt([0, 0, -court.gravity]),
        integrator="implicitfast",
        cone="pyramidal",
    )
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "global", offwidth="1280", offheight="720")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", pos="0 0 12", dir="0 0 -1", directional="true")
    ET.SubElement(
        world,
        "geom",
        name="ground",
        type="plane",
        size=_fmt([court.half_length + 4, court.half_width + 4, 0.1]),
        rgba="0.35 0.55 0.35 1",
        contype="0",
        conaffinity="0",
    )
    # The court's area, visual only.
    ET.SubElement(
        world, "geom", name="court_area", type="box", pos=_fmt([0, 0, 0.001]),
        size=_fmt([court.half_length, court.half_width, 0.0005]), rgba="0.8 0.65 0.45 1",
        contype="0", conaffinity="0", group="1",
    )
    ET.SubElement(
        world,
        "geom",
        name="net",
        type="box",
        pos=_fmt([0, 0, court.net_height / 2]),
        size=_fmt([court.net_half_thickness, court.half_width, court.net_height / 2]),
        rgba="0.95 0.95 0.95 0.5",
        contype="0",
        conaffinity="0",
    )

    rotor_xy = drone.rotor_xy
    for i in range(spec.n_drones):
        team = spec.teams[i]
        x0 = 4.0 if team == 0 else -4.0
        body = ET.SubElement(world, "body", name=f"drone{i}", pos=_fmt([x0, -2 + 2 * (i % 3), 1.5]))
        ET.SubElement(body, "joint", type="free", name=f"drone{i}_joint", damping=_fmt(drone.drag))
        ET.SubElement(body, "inertial", pos="0 0 0", mass=_fmt(drone.mass), diaginertia=_fmt(drone.inertia))
        ET.SubElement(
            body, "geom", name=f"drone{i}_frame", type="box", size=_fmt(drone.frame_half),
            rgba=TEAM_RGBA[team], contype="0", conaffinity="0",
        )
        ET.SubElement(
            body, "geom", name=f"racket{i}", type="cylinder",
            size=_fmt([drone.racket_radius, drone.racket_half_height]), pos=_fmt([0, 0, drone.racket_z]),
            rgba="0.9 0.9 0.2 0.8", contype="0", conaffinity="0",
        )
        for k in range(ROTORS):
            x, y = rotor_xy[k]
            ET.SubElement(body, "site", name=f"drone{i}_rotor{k}", pos=_fmt([x, y, drone.frame_half[2]]),
                          size="0.1 0.005", type="cylinder", rgba="0.2 0.2 0.2 0.4")
    ball_body = ET.SubElement(world, "body", name="ball", pos=_fmt([0, 0, 4]))
    ET.SubElement(ball_body, "joint", type="free", name="ball_joint", damping=_fmt(ball.drag))
    inertia = 2.0 / 3.0 * ball.mass * ball.radius**2  # thin shell
    ET.SubElement(ball_body, "inertial", pos="0 0 0", mass=_fmt(ball.mass), diaginertia=_fmt([inertia] * 3))
    ET.SubElement(ball_body, "geom", name="ball", type="sphere", size=_fmt(ball.radius), rgba="1 0.5 0 1",
                  contype="0", conaffinity="0")

    pairs = ET.SubElement(root, "contact")

    def pair(g1: str, g2: str, **attrs: str) -> None:
        ET.SubElement(pairs, "pair", geom1=g1, geom2=g2, **attrs)

    ball_attrs = {"condim": "1", "solimp": _fmt(contact.solimp)}
    for i in range(spec.n_drones):
        pair("ball", f"racket{i}", solref=_fmt(contact.ball_racket_solref), **ball_attrs)
        pair("ball", f"drone{i}_frame", solref=_fmt(contact.ball_racket_solref), **ball_attrs)
    pair("ball", "net", solref=_fmt(contact.ball_net_solref), **ball_attrs)
    pair("ball", "ground", solref=_fmt(contact.ball_ground_solref), **ball_attrs)
    for i in range(spec.n_drones):
        for g in (f"drone{i}_frame", f"racket{i}"):
            pair(g, "ground", condim="3")
    for i in range(spec.n_drones):
        for j in range(i + 1, spec.n_drones):
            for gi in (f"drone{i}_frame", f"racket{i}"):
                for gj in (f"drone{j}_frame", f"racket{j}"):
                    pair(gi, gj, condim="3")

    actuators = ET.SubElement(root, "actuator")
    for i in range(spec.n_drones):
        for k in range(ROTORS):
            # ctrl is the commanded thrust fraction in [0, 1]; act follows it with the motor time
            # constant (exact first-order filter); force = max thrust x act along the rotor axis,
            # and the yaw moment is the thrust times k_m / k_f times the spin direction.
            ET.SubElement(
                actuators, "general", name=f"drone{i}_rotor{k}", site=f"drone{i}_rotor{k}",
                dyntype="filterexact", dynprm=_fmt(drone.motor_tau), gaintype="fixed",
                gainprm=_fmt(drone.max_rotor_thrust), biastype="none", ctrlrange="0 1",
                actrange="0 1", actlimited="true",
                gear=_fmt([0, 0, 1, 0, 0, drone.moment_ratio * drone.rotor_spin[k]]),
            )

    sensors = ET.SubElement(root, "sensor")
    for i in range(spec.n_drones):
        ET.SubElement(sensors, "contact", name=f"ball_racket{i}", geom1="ball", geom2=f"racket{i}",
                      data="found")
    for i in range(spec.n_drones):
        ET.SubElement(sensors, "contact", name=f"ball_body{i}", geom1="ball", geom2=f"drone{i}_frame",
                      data="found")
    ET.SubElement(sensors, "contact", name="ball_net", geom1="ball", geom2="net", data="found")
    ET.SubElement(sensors, "contact", name="ball_ground", geom1="ball", geom2="ground", data="found")
    for i in range(spec.n_drones):
        ET.SubElement(sensors, "contact", name=f"drone_ground{i}", geom1="ground", body2=f"drone{i}",
                      data="found")
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


@dataclass(frozen=True)
class Layout:
    """Where things are in qpos, qvel, act and sensordata of the compiled model."""

    n_drones: int
    nq: int
    nv: int
    nu: int
    nsensor: int
    # sensordata columns
    ball_racket: slice
    ball_body: slice
    ball_net: int
    ball_ground: int
    drone_ground: slice


def layout_of(model: mujoco.MjModel, n_drones: int) -> Layout:
    def adr(name: str) -> int:
        return int(model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)])

    n = n_drones
    first_racket, first_body, first_ground = adr("ball_racket0"), adr("ball_body0"), adr("drone_ground0")
    assert adr(f"ball_racket{n - 1}") == first_racket + n - 1
    return Layout(
        n_drones=n,
        nq=model.nq,
        nv=model.nv,
        nu=model.nu,
        nsensor=model.nsensordata,
        ball_racket=slice(first_racket, first_racket + n),
        ball_body=slice(first_body, first_body + n),
        ball_net=adr("ball_net"),
        ball_ground=adr("ball_ground"),
        drone_ground=slice(first_ground, first_ground + n),
    )


def build_model(spec: WorldSpec | None = None) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(build_mjcf(spec))


def export_mjcf(path: str | Path, spec: WorldSpec | None = None, what: str = "MJCF file") -> None:
    """Writes the world as MJCF that `mujoco.MjModel.from_xml_path` loads (its folder made if
    missing); a path the system refuses is a `UserError` naming ``what`` and the path."""
    text = build_mjcf(spec)
    with writing(path, what):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text)
