"""InfraVLA Workbench: `streamlit run workbench/app.py` (from the repository root).

Pages: scenario editor (form + 3D scene), rollouts streamed to Rerun, the counterfactual swap and
attribution over CCTV tokens. All logic lives in the `infravla` package; this folder is only UI.
"""

from __future__ import annotations

import sys
from pathlib import Path

import streamlit as st

sys.path.insert(0, str(Path(__file__).resolve().parent))  # `common` and `panels` beside this file

st.set_page_config(page_title="InfraVLA Workbench", page_icon="🤖", layout="wide")

import common  # noqa: E402
from panels import attribution, rollout, scenario, swap  # noqa: E402

from infravla.tasks.editing import summary  # noqa: E402

PAGES = {
    "Scenario": (scenario, "set object placements, blocked aisles, start and goal"),
    "Rollout": (rollout, "run checkpoints closed loop, live in Rerun"),
    "Counterfactual swap": (swap, "does the policy follow the cameras or copy its own view?"),
    "Attribution": (attribution, "which tokens a prediction depends on"),
}

with st.sidebar:
    st.title("InfraVLA Workbench")
    st.caption(
        "Navigation policies that see a warehouse through the robot's own camera and the building's four "
        "ceiling (CCTV) cameras. Find out whether a policy really looks at the cameras."
    )
    if "page" not in st.session_state:  # a reload is a new session: the page it showed is in the URL
        asked = st.query_params.get("page", "")
        st.session_state["page"] = asked if asked in PAGES else next(iter(PAGES))
    page = st.radio("View", list(PAGES), key="page", captions=[d for _, d in PAGES.values()])
    st.query_params["page"] = page
    common.warm_up()
    sc = common.scenario()
    if page == "Scenario" and st.session_state.get("last_page", "Scenario") != "Scenario":
        # Streamlit dropped the form's widgets while another page showed: rebuild them from the current
        # scenario, not the one the form was first built from, so coming back keeps every edit.
        common.set_scenario(sc)
    st.session_state["last_page"] = page
    st.divider()
    st.markdown(f"**Current scenario**: `{sc.name or sc.task}`")
    st.caption(summary(sc))
    st.fragment(common.running_status, run_every=1.0 if common.running() else None)()
    st.caption(f"Recordings: `{common.recordings()}/` · servers on `{common.options().host}`")
    address = st.get_option("server.address")
    if address not in ("127.0.0.1", "localhost", "::1") and common.options().host == "127.0.0.1":
        st.warning(
            f"Streamlit listens on `{address or 'every interface'}`. Started outside the repository root? Its "
            "`.streamlit/config.toml` binds 127.0.0.1; or pass `--server.address 127.0.0.1`."
        )

PAGES[page][0].render()
