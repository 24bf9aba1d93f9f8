"""Forward-kinematics fixtures for flowhoi-retarget, computed by pinocchio (an independent
URDF implementation) on the bundled Allegro URDFs.

    pip install pin numpy
    python3 scripts/make_retarget_fixtures.py

Writes crates/retarget/tests/fixtures/allegro_fk.json: for each hand, a few joint vectors
(given by joint name) and the world position and rotation matrix of every link frame.
"""
import json
import pathlib

import numpy as np
import pinocchio as pin

ROOT = pathlib.Path(__file__).resolve().parent.parent
ASSETS = ROOT / "crates/retarget/assets/allegro"
OUT = ROOT / "crates/retarget/tests/fixtures/allegro_fk.json"


def cases_for(urdf):
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    rng = np.random.default_rng(2026)
    names = [model.names[i] for i in range(1, model.njoints)]
    cases = []
    for c in range(4):
        q = np.zeros(model.nq)
        by_name = {}
        for i in range(1, model.njoints):
            lo = model.lowerPositionLimit[model.joints[i].idx_q]
            hi = model.upperPositionLimit[model.joints[i].idx_q]
            v = 0.0 if c == 0 else float(rng.uniform(lo, hi))
            q[model.joints[i].idx_q] = v
            by_name[model.names[i]] = v
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        links = {}
        for f in model.frames:
            if f.type == pin.FrameType.BODY:
                m = data.oMf[model.getFrameId(f.name)]
                links[f.name] = {
                    "translation": m.translation.tolist(),
                    "rotation": m.rotation.tolist(),
                }
        cases.append({"q": by_name, "links": links})
    return {"joint_names_pinocchio_order": names, "cases": cases}


def main():
    out = {
        "generator": "pinocchio " + pin.__version__,
        "right": cases_for(ASSETS / "allegro_hand_right.urdf"),
        "left": cases_for(ASSETS / "allegro_hand_left.urdf"),
    }
    OUT.write_text(json.dumps(out, indent=1))
    print("wrote", OUT)


if __name__ == "__main__":
    main()
