"""The generated MJCF/URDF agree with the reference numbers and with the generator."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from casml.backends import nao_model
from casml.backends.nao_model import (
    ARM_JOINTS,
    EFFECTOR,
    MJCF_FILE,
    URDF_FILE,
    asset_path,
    load_arm_model,
)

ZERO_POSE_EFFECTOR = (0.2187, 0.1130, 0.0877)


@pytest.fixture(scope="module")
def reference() -> dict:
    return yaml.safe_load(asset_path("nao_h25_arm.yaml").read_text(encoding="utf-8"))


def test_committed_assets_equal_generator_output() -> None:
    assert asset_path(MJCF_FILE).read_text(encoding="utf-8") == nao_model.mjcf()
    assert asset_path(URDF_FILE).read_text(encoding="utf-8") == nao_model.urdf()


def test_numpy_fk_at_zero_joints_matches_reference() -> None:
    position = load_arm_model().forward(np.zeros(5))
    np.testing.assert_allclose(position, ZERO_POSE_EFFECTOR, atol=5e-5)
    np.testing.assert_allclose(position, load_arm_model().zero_pose_effector, atol=1e-9)


def test_arm_mass_matches_reference(reference: dict) -> None:
    total = sum(j.child.mass for j in load_arm_model().joints)
    assert total == pytest.approx(reference["reference"]["arm_mass"], abs=1e-5)


def test_numpy_jacobian_matches_finite_differences() -> None:
    model = load_arm_model()
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(model.lower, model.upper)
        _, jac = model.forward_jacobian(q)
        h = 1e-6
        numeric = np.column_stack(
            [(model.forward(q + h * e) - model.forward(q - h * e)) / (2 * h) for e in np.eye(5)]
        )
        np.testing.assert_allclose(jac, numeric, atol=1e-8)


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split()]


def test_urdf_matches_reference(reference: dict) -> None:
    root = ET.fromstring(asset_path(URDF_FILE).read_text(encoding="utf-8"))
    joints = {j.get("name"): j for j in root.iter("joint")}
    links = {link.get("name"): link for link in root.iter("link")}
    for spec in reference["joints"]:
        joint = joints[spec["name"]]
        assert joint.get("type") == "revolute"
        assert _floats(joint.find("origin").get("xyz")) == pytest.approx(spec["origin"])
        assert _floats(joint.find("axis").get("xyz")) == pytest.approx(spec["axis"])
        limit = joint.find("limit")
        assert float(limit.get("lower")) == spec["limit"][0]
        assert float(limit.get("upper")) == spec["limit"][1]
        assert float(limit.get("velocity")) == spec["velocity"]
        assert float(limit.get("effort")) == spec["effort"]
        link = links[spec["child"]]
        ref = reference["links"][spec["child"]]
        inertial = link.find("inertial")
        assert float(inertial.find("mass").get("value")) == ref["mass"]
        assert _floats(inertial.find("origin").get("xyz")) == pytest.approx(ref["com"])
        inertia = inertial.find("inertia")
        got = [float(inertia.get(k)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")]
        assert got == pytest.approx(ref["inertia"], rel=1e-9)
    effector = joints["LHand_effector"]
    assert effector.get("type") == "fixed"
    assert effector.find("child").get("link") == EFFECTOR
    assert _floats(effector.find("origin").get("xyz")) == pytest.approx(
        reference["end_effector"]["origin"]
    )


def test_mjcf_matches_reference(reference: dict) -> None:
    root = ET.fromstring(asset_path(MJCF_FILE).read_text(encoding="utf-8"))
    bodies = {b.get("name"): b for b in root.iter("body")}
    assert root.find("option").get("integrator") == "implicitfast"
    assert root.find("option/flag").get("contact") == "disable"
    assert bodies["torso"].find("joint") is None  # welded to the world
    actuators = {a.get("joint"): a for a in root.iter("position")}
    for spec in reference["joints"]:
        body = bodies[spec["child"]]
        joint = body.find("joint")
        assert joint.get("name") == spec["name"]
        assert _floats(body.get("pos")) == pytest.approx(spec["origin"])
        assert _floats(joint.get("axis")) == pytest.approx(spec["axis"])
        assert _floats(joint.get("range")) == pytest.approx(spec["limit"])
        ref = reference["links"][spec["child"]]
        inertial = body.find("inertial")
        assert float(inertial.get("mass")) == ref["mass"]
        assert _floats(inertial.get("pos")) == pytest.approx(ref["com"])  # about the CoM
        ixx, ixy, ixz, iyy, iyz, izz = ref["inertia"]
        full = _floats(inertial.get("fullinertia"))  # MJCF order: xx yy zz xy xz yz
        assert full == pytest.approx([ixx, iyy, izz, ixy, ixz, iyz], rel=1e-9)
        assert _floats(actuators[spec["name"]].get("forcerange")) == pytest.approx(
            [-spec["effort"], spec["effort"]]
        )
    assert [j.get("name") for j in root.iter("joint")] == list(ARM_JOINTS)


def test_mujoco_model_inertia_is_the_reference() -> None:
    mujoco = pytest.importorskip("mujoco")
    model = mujoco.MjModel.from_xml_path(str(asset_path(MJCF_FILE)))
    arm = load_arm_model()
    for joint in arm.joints:
        body = model.body(joint.child.name)
        assert body.mass[0] == pytest.approx(joint.child.mass)
        np.testing.assert_allclose(body.ipos, joint.child.com, atol=1e-12)
        ixx, ixy, ixz, iyy, iyz, izz = joint.child.inertia
        tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        # MuJoCo stores principal moments and the rotation to principal axes
        np.testing.assert_allclose(np.sort(body.inertia), np.linalg.eigvalsh(tensor), rtol=1e-6)
