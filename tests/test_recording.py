"""Rollouts as Rerun recordings: what a saved .rrd holds, live streaming, and no half-written files."""

import re
from urllib.parse import quote

import numpy as np
import pytest

from infravla.policy.checkpoint import load_policy
from infravla.tasks import generators as gen
from infravla.viz.recording import (
    RecordingError,
    record_rollout,
    recording_columns,
    recording_entities,
    verify_recording,
    waypoints_world,
)


@pytest.fixture(scope="module")
def semantic_policy():
    return load_policy("semantic-stage1")[0]


def test_a_saved_rollout_holds_the_views_waypoints_and_plan(semantic_policy, tmp_path):
    sc = gen.testset("semantic", "test")[1]
    rec, saved, recorder = record_rollout(
        semantic_policy, sc, save=tmp_path / "a.rrd", latest=tmp_path / "run.rrd", max_steps=6, attribution_every=3
    )
    assert saved.path == tmp_path / "a.rrd" and saved.latest == tmp_path / "run.rrd"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.rrd", "run.rrd"]  # no temporary file left
    verify_recording(saved.path)
    ents = recording_entities(saved.latest)
    for e in [
        "/cctv/NW",
        "/cctv/NE",
        "/cctv/SW",
        "/cctv/SE",
        "/robot/onboard",
        "/plan/waypoints",
        "/plan/shelves",
        "/plan/objects",
        "/plan/astar",
        "/plan/robot",
        "/plan/executed",
        "/metrics/goal_distance_m",
        "/attribution/heatmaps",
        "/attribution/shares/cctv_NW",
        "/outcome",
    ]:
        assert e in ents, e
    assert rec.steps == 6 and sorted(recorder.attributions) == [0, 3]
    # camera frames as raw pixels: the web viewer fades a panel until it has decoded an encoded image,
    # which at the rollout's frame rate kept the ceiling panels faded for the whole run
    cols = recording_columns(saved.latest)
    for e in ["/cctv/NW", "/cctv/SE", "/robot/onboard"]:
        assert "Image:buffer" in cols[e] and not any(c.startswith("EncodedImage") for c in cols[e]), cols[e]
    for att in recorder.attributions.values():
        assert sum(att.shares.values()) == pytest.approx(1.0, abs=1e-6)


def test_an_interrupted_rollout_leaves_no_file(semantic_policy, tmp_path):
    sc = gen.testset("semantic", "test")[0]

    def boom(step):
        if step.t == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        record_rollout(semantic_policy, sc, save=tmp_path / "b.rrd", max_steps=10, on_step=boom)
    assert list(tmp_path.iterdir()) == []


def test_a_stopped_rollout_is_saved_and_marked(semantic_policy, tmp_path):
    import threading

    stop = threading.Event()
    sc = gen.testset("semantic", "test")[0]

    def halt(step):
        if step.t == 2:
            stop.set()

    rec, saved, _ = record_rollout(semantic_policy, sc, save=tmp_path / "c.rrd", max_steps=50, on_step=halt, stop=stop)
    assert rec.steps == 2 and rec.extra["stopped"]
    verify_recording(saved.path)


def test_verify_rejects_a_corrupt_recording(tmp_path):
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"RRF2" + bytes(64))
    with pytest.raises(RecordingError, match="bad.rrd"):
        verify_recording(bad)


def test_waypoints_world_frame():
    wp = np.array([[1.0, 0.0], [0.0, 2.0]])
    out = waypoints_world((1.0, 2.0, np.pi / 2), wp)
    assert out == pytest.approx(np.array([[1.0, 3.0], [-1.0, 2.0]]))


def test_rollout_cli_writes_a_recording(tmp_path, capsys):
    from infravla.cli import main

    sc = gen.testset("spatial", "test")[0]
    f = tmp_path / "s.json"
    f.write_text(sc.to_json())
    out = tmp_path / "rec" / "run.rrd"
    assert (
        main(
            [
                "rollout",
                "--checkpoint",
                "spatial-stage1",
                "--scenario",
                str(f),
                "--out",
                str(out),
                "--max-steps",
                "5",
                "--quiet",
                "--json",
            ]
        )
        == 0
    )
    verify_recording(out)
    # the wrong task's checkpoint is a clear error, and nothing is written
    bad = tmp_path / "x.rrd"
    assert main(["rollout", "--checkpoint", "semantic-stage1", "--scenario", str(f), "--out", str(bad), "--quiet"]) == 2
    assert "semantic task" in capsys.readouterr().err and not bad.exists()


def test_the_live_viewer_page_loads_nothing_from_another_host():
    """The web viewer's own page links web fonts and an analytics script and its welcome screen fetches
    an examples manifest from rerun.io; the workbench's viewer serves it without them (issue 37)."""
    import urllib.request

    from infravla.viz.viewer import LiveViewer

    v = LiveViewer()
    try:
        page = urllib.request.urlopen(v.url, timeout=30).read().decode()
        assert "re_viewer" in page  # the viewer itself is there
        assert not re.findall(r"(?:src|href)=\"(https?://[^\"]+)\"", page)
        # its analytics turned off by the first script on the page, before the viewer's own
        head = page.index("<head")
        assert page.index("analytics_enabled = false", head) < page.index("<script", head + 1) + 400
        assert page.index("analytics_enabled = false") < page.index("re_viewer")
        assert "manifest_url=" in v.url and "127.0.0.1" in v.url.split("manifest_url=")[1].replace("%3A", ":")
        with urllib.request.urlopen(f"http://127.0.0.1:{v.web_port}/examples_manifest.json", timeout=10) as r:
            assert r.read() == b"[]"
        with urllib.request.urlopen(f"http://127.0.0.1:{v.web_port}/re_viewer.js", timeout=30) as r:
            assert r.status == 200 and len(r.read()) > 10_000  # the viewer's files pass through
        # embedded in a page at one loopback name, the viewer's page is on the other (its own renderer
        # process); the stream it opens stays where it is
        for page_host, host in (("127.0.0.1", "localhost"), ("localhost", "127.0.0.1"), (None, "127.0.0.1")):
            url = v.url_for(page_host)
            assert url.startswith(f"http://{host}:{v.web_port}/?url=") and quote(v.uri, safe="") in url
        assert v.url_for("workbench.example.org") == v.url
    finally:
        v.close()


def test_embedded_pages_are_served_on_the_other_loopback_name_only_where_both_are_this_machine():
    from infravla.viz.processes import embed_host

    assert embed_host("127.0.0.1", "127.0.0.1") == "localhost"
    assert embed_host("127.0.0.1", "localhost") == "127.0.0.1"
    assert embed_host("localhost", "localhost") == "127.0.0.1"
    assert embed_host("127.0.0.1", None) == "127.0.0.1"  # no page known: as configured
    assert embed_host("127.0.0.1", "lab-server") == "127.0.0.1"
    assert embed_host("lab-server", "lab-server") == "lab-server"  # a --public-host is the user's choice


def test_every_viewer_panel_names_its_checkpoint():
    """Two viewers side by side each say whose rollout they show, in every panel (issue 37)."""
    from infravla.viz.recording import blueprint

    def views(c):  # every view in the blueprint's container tree
        return [c] if hasattr(c, "origin") else [v for k in c.contents for v in views(k)]

    for attribution in (None, "tokens", "pixels"):
        bp = blueprint("semantic-stage2 on semantic-test-000-barrel", tag="semantic-stage2", attribution=attribution)
        panels = [str(v.name) for v in views(bp.root_container)]
        assert len(panels) >= 7 and all(n.startswith("semantic-stage2 · ") for n in panels), panels
        origins = {str(v.origin) for v in views(bp.root_container)}
        # no panel that would say "No data available" all along: attribution panels only where it is logged
        want = {None: set(), "tokens": {"attribution/heatmaps", "attribution/shares"}}.get(
            attribution, {"attribution/pixel_heatmaps", "attribution/pixel_shares"}
        )
        assert {o for o in origins if "attribution" in o} == want, origins


def test_the_viewer_serves_saved_recordings_by_file_name_only(tmp_path):
    import urllib.error
    import urllib.request

    from infravla.viz.viewer import LiveViewer

    (tmp_path / "a.rrd").write_bytes(b"RRF2 a recording")
    (tmp_path / "notes.txt").write_text("not a recording")
    v = LiveViewer()
    try:
        v.serve_recordings(tmp_path)
        assert "recordings%2Fa.rrd" in v.replay_url(tmp_path / "a.rrd")
        # in a page at 127.0.0.1 the viewer and the file it opens are both on localhost: one origin
        url = v.replay_url(tmp_path / "a.rrd", "127.0.0.1")
        assert url.startswith(f"http://localhost:{v.web_port}/?url=")
        assert quote(f"http://localhost:{v.web_port}/recordings/a.rrd", safe="") in url
        base = f"http://127.0.0.1:{v.web_port}/recordings/"
        assert urllib.request.urlopen(base + "a.rrd", timeout=10).read() == b"RRF2 a recording"
        for bad in ("notes.txt", "..%2F" + tmp_path.name + "%2Fa.rrd", ".a.rrd", "missing.rrd"):
            with pytest.raises(urllib.error.HTTPError):
                urllib.request.urlopen(base + bad, timeout=10)
    finally:
        v.close()
