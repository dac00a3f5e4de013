"""The documentation stays true to the repository: docs/results.md and the README's results block are what
scripts/build_results.py builds from docs/results/*.json, the README stays short and keeps the quick-start
commands CI runs, and the links of the pages built here resolve."""

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "build_results.py"
README = ROOT / "README.md"


def _build_results():
    spec = importlib.util.spec_from_file_location("build_results", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["build_results"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_results_page_is_current():
    r = subprocess.run([sys.executable, str(SCRIPT), "--check"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr + "\nrun: python scripts/build_results.py --write"


def test_results_build_ignores_a_results_file_without_rows(tmp_path, monkeypatch):
    b = _build_results()
    page = b.build_page({})
    for f in (ROOT / "docs" / "results").glob("*.json"):
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "brand_new_results.json").write_text(json.dumps({"run": {"sr": 0.5, "rollouts": 2}}))
    monkeypatch.setattr(b, "RESULTS_DIR", tmp_path)
    assert b.build_page({}) == page


def test_results_rows_name_existing_files_and_notebook_entries():
    b = _build_results()
    for t in b.TABLES:
        for r in t.rows:
            assert (ROOT / "docs" / "results" / r.file).is_file(), (t.id, r.id, r.file)
            assert (ROOT / "docs" / "notebook" / r.notebook).is_file(), (t.id, r.id, r.notebook)


def test_readme_is_short_and_keeps_the_quick_start():
    text = README.read_text()
    assert len(README.read_bytes()) <= 12 * 1024
    assert "pip install torch==2.13.0 && pip install -e . && streamlit run workbench/app.py" in text
    assert 'pip install torch==2.13.0 && pip install -e ".[dev]" && python -m pytest' in text
    assert "<!-- results:begin -->" in text and "<!-- results:end -->" in text


def _slug(heading: str) -> str:
    s = re.sub(r"[^\w\- ]", "", heading.strip().lstrip("#").strip().lower())
    return s.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    out, seen, fence = set(), {}, False
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and re.match(r"#{1,6} ", line):
            s = _slug(line)
            n = seen.get(s, 0)
            out.add(s if n == 0 else f"{s}-{n}")
            seen[s] = n + 1
    return out


def test_links_of_the_built_pages_resolve():
    pages = [
        README,
        ROOT / "recordings" / "README.md",
        ROOT / "docs" / "results.md",
        ROOT / "docs" / "guide.md",
        ROOT / "docs" / "benchmarks.md",
        *sorted((ROOT / "docs" / "notebook").glob("*.md")),
    ]
    bad = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+:", target):
                continue
            path, _, anchor = target.partition("#")
            dest = (page.parent / path) if path else page
            if not dest.exists():
                bad.append(f"{page.relative_to(ROOT)}: {target}")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                bad.append(f"{page.relative_to(ROOT)}: {target} (no such heading)")
    assert not bad, "\n".join(bad)


def test_notebook_index_lists_every_entry():
    nb = ROOT / "docs" / "notebook"
    index = (nb / "README.md").read_text()
    for entry in nb.glob("*.md"):
        if entry.name != "README.md":
            assert f"]({entry.name})" in index, entry.name


def _bench_record(name: str, figures: dict) -> dict:
    from infravla.bench import record

    return record(name, f"infravla bench {name}", figures)


def test_benchmarks_page_judges_each_target_on_the_saved_figure(tmp_path):
    b = _build_results()
    (tmp_path / "bench").mkdir()
    figures = {"attribution_s_per_frame": 0.7, "swap_probe_s": 75.0, "probe_end_to_end_s": 20.0}
    (tmp_path / "bench" / "probes.json").write_text(json.dumps(_bench_record("probes", figures)))
    page = b.benchmarks_page.build(tmp_path)
    rows = {line.split("|")[1].strip(" `"): line for line in page.splitlines() if line.startswith("| `")}
    assert "**met**" in rows["attribution_s_per_frame"]
    assert "**not met**" in rows["swap_probe_s"] and "| 75.0 |" in rows["swap_probe_s"]
    assert "**met**" in rows["probe_end_to_end_s"]
    # a benchmark with no saved run says so instead of showing old figures
    assert page.count("Not run yet.") == len(b.benchmarks_page.BENCHES) - 1


def test_benchmarks_page_covers_every_benchmark():
    from infravla.bench import BENCHES

    b = _build_results()
    assert [x.name for x in b.benchmarks_page.BENCHES] == list(BENCHES)
    for x in b.benchmarks_page.BENCHES:
        saved = ROOT / "docs" / "results" / "bench" / f"{x.name}.json"
        assert saved.is_file(), f"no saved run of bench {x.name}: infravla bench {x.name} --out {saved}"
        figures = json.loads(saved.read_text())["figures"]
        assert {t.figure for t in x.targets} <= set(figures), x.name


def test_bench_out_saves_the_machine_with_the_figures(tmp_path):
    out = tmp_path / "sim.json"
    r = subprocess.run(
        [sys.executable, "-m", "infravla.cli", "bench", "sim", "--out", str(out)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    rec = json.loads(out.read_text())
    assert rec["bench"] == "sim" and rec["command"] == "infravla bench sim"
    assert rec["machine"]["cores"] >= 1 and rec["machine"]["cpu"]
    assert rec["figures"]["render_ms_per_cctv_view"] > 0
    assert list(tmp_path.iterdir()) == [out]  # nothing else left behind


def test_bench_out_to_an_unwritable_path_fails_before_the_run(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "infravla.cli", "bench", "policy", "--out", "/proc/nowhere/policy.json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--out" in r.stderr, r.stderr
