"""DVC sees everything a stage runs (issue 16, item 2).

For every stage of ``dvc.yaml`` whose command is ``python -m <module>``, the import closure of that entry point
inside the repository's own packages (``pipeline``, ``schemas``) is computed from the source with ``ast`` —
every ``import``/``from … import`` anywhere in a module (top level or inside a function), transitively, with
the ``__init__.py`` of every package on the way — and every module file of it must be covered by a ``deps``
entry of the stage (the file itself or a folder holding it). A behaviour change in any module a stage runs
then reruns the stage. ``test_checker_catches_a_removed_dep`` shows the check fails when a dep is removed.

No extras either: a code dep (a ``pipeline/...`` or ``schemas/...`` entry) that holds a module the stage does not
run reruns the stage for nothing, so every ``.py`` file a listed code dep covers must be in the closure, and a
listed data file of a package (``DATA_FILES``: ``paper_figures.yaml``, the C templates) must be read by a module of
the closure (``test_checker_catches_an_extra_dep``).

The code deps of every stage are generated from the closure (``closure_deps``: a folder when the stage runs every
module under it, else the files). After moving or adding modules, print or rewrite them in ``dvc.yaml``:

    python -m tests.test_dvc_deps            # print each stage's code deps and what differs from dvc.yaml
    python -m tests.test_dvc_deps --write    # rewrite the code deps in dvc.yaml (other deps, comments kept)
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from pipeline import codedeps
from pipeline.codedeps import DATA_FILES, PACKAGES, module_file
from pipeline.stages.code_fingerprint import STAGES as FINGERPRINTED

ROOT = Path(__file__).resolve().parents[1]
#: Where the ``code_<stage>`` stages write the fingerprint of a per-campaign stage's modules (pipeline/stages/
#: code_fingerprint.py); a ``<stage>@<campaign>`` stage lists that file instead of the modules.
FINGERPRINT = "data/code/{}.json"


def _module_file(dotted: str) -> Path | None:
    return module_file(dotted, ROOT)


def import_closure(entry: str) -> frozenset[Path]:
    """Every repo module file that ``python -m entry`` imports, transitively (entry included)."""
    return codedeps.import_closure(entry, ROOT)


def _stages(text: str | None = None) -> dict[str, dict]:
    """Every stage with a ``python -m`` entry point: its module, deps, and for a ``code_<stage>`` stage the module
    it fingerprints (``target``)."""
    doc = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8") if text is None else text)
    out = {}
    for name, st in doc["stages"].items():
        body = st.get("do", st)
        m = re.match(r"python -m ([\w.]+)", body.get("cmd", ""))
        if m:
            t = re.search(r"--stage (\w+)", body["cmd"]) if m.group(1) == "pipeline.stages.code_fingerprint" else None
            out[name] = {"module": m.group(1), "deps": [str(d) for d in body.get("deps", [])],
                         "target": f"pipeline.stages.{t.group(1)}" if t else None}
    return out


def _fingerprint_of(module: str) -> str | None:
    """The fingerprint file a stage running ``module`` lists instead of its modules (None: it lists them)."""
    stage = module.rpartition(".")[2]
    return FINGERPRINT.format(stage) if module.startswith("pipeline.stages.") and stage in FINGERPRINTED else None


def stage_closure(module: str, target: str | None = None) -> frozenset[Path]:
    """The module files a stage's deps must cover: its entry point's closure, and for a ``code_<stage>`` stage
    also the closure of the module it fingerprints (its out changes with them)."""
    return import_closure(module) | (import_closure(target) if target else frozenset())


def missing_deps(module: str, deps: list[str], target: str | None = None) -> list[str]:
    """Repo-relative module files of the stage's closure that no dep of ``deps`` covers (a listed fingerprint file
    ``data/code/<stage>.json`` covers the closure of ``pipeline.stages.<stage>``)."""
    covered = [d.rstrip("/") for d in deps if "${" not in d]
    via = set()
    for d in covered:
        m = re.fullmatch(FINGERPRINT.format(r"(\w+)"), d)
        if m and m.group(1) in FINGERPRINTED:
            via |= import_closure(f"pipeline.stages.{m.group(1)}")
    miss = []
    for f in sorted(stage_closure(module, target)):
        rel = f.relative_to(ROOT).as_posix()
        if f not in via and not any(rel == d or rel.startswith(d + "/") for d in covered):
            miss.append(rel)
    return miss


def _is_code_dep(dep: str) -> bool:
    """A dep the generator writes: a package file or folder, or a fingerprint file of ``data/code/``."""
    return any(dep == p or dep.startswith(p + "/") for p in PACKAGES) or bool(
        re.fullmatch(FINGERPRINT.format(r"\w+"), dep))


def _py_files(dep: str) -> list[str]:
    """Repo-relative module files a dep covers (itself, or every .py under the folder)."""
    path = ROOT / dep
    if path.is_dir():
        return sorted(f.relative_to(ROOT).as_posix() for f in path.rglob("*.py") if "__pycache__" not in f.parts)
    return [dep] if dep.endswith(".py") else []


def extra_deps(module: str, deps: list[str], target: str | None = None) -> list[str]:
    """Code deps of ``deps`` that cover something the stage does not run: a module file outside its closure
    (a file, or a folder holding one), a package data file whose reader is not in the closure, or a fingerprint
    file of another stage's modules."""
    closure = {f.relative_to(ROOT).as_posix() for f in stage_closure(module, target)}
    extra = []
    for dep in (d.rstrip("/") for d in deps if "${" not in d):
        if not _is_code_dep(dep):
            continue
        if dep.startswith("data/code/"):
            if dep != _fingerprint_of(module):
                extra.append(f"{dep} (the fingerprint of another stage's modules)")
            continue
        if dep in DATA_FILES:
            if DATA_FILES[dep] not in closure:
                extra.append(f"{dep} (read by {DATA_FILES[dep]}, which the stage does not run)")
            continue
        outside = [f for f in _py_files(dep) if f not in closure]
        if outside or not (ROOT / dep).exists():
            extra.append(f"{dep} ({', '.join(outside) if outside else 'no such file'})")
    return extra


def closure_deps(module: str, target: str | None = None) -> list[str]:
    """The code deps a stage needs, no more: for a fingerprinted per-campaign stage its fingerprint file alone;
    else a package folder when the stage runs every module under it (and its data files are read), else the
    module files; the package data files its modules read."""
    fp = _fingerprint_of(module)
    if fp is not None:
        return [fp]
    closure = {f.relative_to(ROOT).as_posix() for f in stage_closure(module, target)}
    folders = set()
    for f in closure:
        for parent in Path(f).parents:
            if parent.as_posix() not in (".",) + PACKAGES[:1]:      # never the whole of pipeline/
                folders.add(parent.as_posix())
    full = {d for d in folders if not extra_deps(module, [d], target)}
    tops = {d for d in full if not any(d.startswith(o + "/") for o in full)}
    out = {d for d in tops}
    out |= {f for f in closure if not any(f.startswith(d + "/") for d in tops)}
    out |= {data for data, reader in DATA_FILES.items()
            if reader in closure and not any(data.startswith(d + "/") for d in tops)}
    entry = _module_file(module).relative_to(ROOT).as_posix()
    return [entry] + sorted(out - {entry})


STAGES = _stages()


def test_every_stage_with_a_python_entry_point_is_checked():
    assert len(STAGES) >= 12, sorted(STAGES)
    for name, st in STAGES.items():
        assert _module_file(st["module"]) is not None, f"stage {name}: entry point {st['module']} has no source"


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_dvc_lists_every_module_the_stage_runs(stage):
    st = STAGES[stage]
    miss = missing_deps(st["module"], st["deps"], st["target"])
    assert not miss, (f"dvc.yaml stage '{stage}' ({st['module']}) runs these modules without listing them (or "
                      f"their folder) in deps, so a change there would not rerun it: {', '.join(miss)}")


def test_checker_catches_a_removed_dep():
    st = STAGES["code_label"]                    # the label stage's modules, listed once for every campaign
    assert not missing_deps(st["module"], st["deps"], st["target"])
    closure = {f.relative_to(ROOT).as_posix() for f in import_closure(st["target"])}
    assert "pipeline/labels/refine.py" in closure and "pipeline/physics/plant.py" in closure
    without = [d for d in st["deps"] if d != "pipeline/physics/plant.py"]
    assert missing_deps(st["module"], without, st["target"]) == ["pipeline/physics/plant.py"]
    without = [d for d in st["deps"] if d != "pipeline/labels"]           # a folder dep
    miss = missing_deps(st["module"], without, st["target"])
    assert "pipeline/labels/refine.py" in miss and all(m.startswith("pipeline/labels/") for m in miss)
    # a campaign's label stage: its fingerprint file covers the modules; without it, every module is missing
    per = STAGES["label"]
    assert "data/code/label.json" in per["deps"] and not missing_deps(per["module"], per["deps"])
    miss = missing_deps(per["module"], [d for d in per["deps"] if d != "data/code/label.json"])
    assert {"pipeline/labels/refine.py", "pipeline/physics/plant.py"} <= set(miss)
    # another stage's fingerprint does not cover it, and is an extra dep
    assert missing_deps(per["module"], ["data/code/fuse.json"])
    assert extra_deps(per["module"], per["deps"] + ["data/code/fuse.json"])


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_dvc_lists_no_module_the_stage_does_not_run(stage):
    st = STAGES[stage]
    extra = extra_deps(st["module"], st["deps"], st["target"])
    assert not extra, (f"dvc.yaml stage '{stage}' ({st['module']}) lists code it does not run, so a change there "
                       f"reruns it for nothing: {'; '.join(extra)} (regenerate: python -m tests.test_dvc_deps --write)")


def test_checker_catches_an_extra_dep():
    st = STAGES["fusion_summary"]
    assert not extra_deps(st["module"], st["deps"])
    closure = {f.relative_to(ROOT).as_posix() for f in import_closure(st["module"])}
    assert "pipeline/learn/train.py" not in closure and "pipeline/paper.py" not in closure
    # a module it does not run, a folder holding one, and a data file whose reader it does not run
    extra = extra_deps(st["module"], st["deps"] + ["pipeline/learn/train.py", "pipeline/reports",
                                                   "pipeline/paper_figures.yaml"])
    assert [e.split(" ")[0] for e in extra] == ["pipeline/learn/train.py", "pipeline/reports",
                                                "pipeline/paper_figures.yaml"]
    assert "pipeline/reports/quality.py" in extra[1]


def test_generated_deps_are_the_closure_and_cover_it():
    for name, st in STAGES.items():
        gen = closure_deps(st["module"], st["target"])
        assert not missing_deps(st["module"], gen, st["target"]), name
        assert not extra_deps(st["module"], gen, st["target"]), name
        assert len(gen) == len(set(gen)), name
        assert gen[0].startswith("pipeline/stages/") or gen == [f"data/code/{name}.json"], name
    # the code stage of label: label runs every module of pipeline/labels: the folder, not its files; it does not
    # run pipeline/physics/quasistatic.py, so physics is listed file by file (a change there does not rerun it)
    label = closure_deps(STAGES["code_label"]["module"], STAGES["code_label"]["target"])
    assert "pipeline/labels" in label and not any(d.startswith("pipeline/labels/") for d in label)
    assert "pipeline/physics/plant.py" in label and "pipeline/physics" not in label
    assert "pipeline/physics/quasistatic.py" not in label
    assert "pipeline/codedeps.py" in label and "pipeline/stages/code_fingerprint.py" == label[0]


def test_every_per_campaign_stage_goes_through_its_fingerprint():
    """Each fingerprinted stage has its code stage, which writes the file the per-campaign stage lists; and the
    fingerprint holds exactly the files the code stage lists (so the out changes iff one of its deps does)."""
    doc = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))["stages"]
    for stage in FINGERPRINTED:
        code = doc[f"code_{stage}"]
        assert code["outs"] == [f"data/code/{stage}.json"], stage
        assert STAGES[stage]["deps"][0] == f"data/code/{stage}.json", stage
        files = set(codedeps.fingerprint(f"pipeline.stages.{stage}")["files"])
        listed = {f for d in STAGES[f"code_{stage}"]["deps"] for f in (_py_files(d) or [d])}
        tool = {f.relative_to(ROOT).as_posix() for f in import_closure("pipeline.stages.code_fingerprint")}
        assert files <= listed and listed - files <= tool, (stage, sorted(listed ^ files))


def test_dvc_yaml_is_its_own_rewrite():
    text = (ROOT / "dvc.yaml").read_text(encoding="utf-8")
    new, changes = rewrite(text)
    assert not changes and new == text, (f"the code deps of {sorted(changes)} are not the generated ones: "
                                         "python -m tests.test_dvc_deps --write")



def test_rewrite_restores_a_broken_deps_list():
    text = (ROOT / "dvc.yaml").read_text(encoding="utf-8")
    broken = text.replace("pipeline/learn/model.py, ", "pipeline/scenarios.py, ", 1)   # train: one gone, one extra
    assert broken != text
    new, changes = rewrite(broken)
    assert changes["train"] == (["pipeline/learn/model.py"], ["pipeline/scenarios.py"])
    assert new == text                  # every other dep, the order and the comments kept


def test_every_data_file_of_the_packages_has_its_reader():
    tracked = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*")
               if p.is_file() and p.suffix not in (".py", ".pyc", ".nbi", ".nbc") and "__pycache__" not in p.parts]
    for p in tracked:
        rel = p.relative_to(ROOT).as_posix()
        assert any(rel == d or rel.startswith(d + "/") for d in DATA_FILES), f"{rel}: add it to DATA_FILES"
    for data, reader in DATA_FILES.items():
        assert (ROOT / data).exists() and (ROOT / reader).is_file(), data
        assert Path(data).name in (ROOT / reader).read_text(encoding="utf-8"), f"{reader} does not read {data}"


def test_closure_follows_relative_and_function_level_imports(tmp_path):
    closure = {f.relative_to(ROOT).as_posix() for f in import_closure("pipeline.evaluation.run")}
    # the evaluation imports the model code and the physics through relative imports (``..model``: a module of
    # the parent package), and the report imports ``..tracking`` inside a function (mlflow loads only when it logs)
    assert {"pipeline/learn/model.py", "pipeline/physics/plant.py", "pipeline/__init__.py", "pipeline/tracking.py",
            "pipeline/evaluation/__init__.py", "pipeline/evaluation/report.py"} <= closure


# ---------------------------------------------------------------- print / rewrite the code deps of dvc.yaml

def _deps_span(lines: list[str], stage: str) -> tuple[int, int, bool]:
    """(first line, end line (exclusive), flow style) of the ``deps:`` value of ``stage`` in dvc.yaml's lines."""
    start = next(i for i, ln in enumerate(lines) if re.match(rf"^  {re.escape(stage)}:\s*(#.*)?$", ln))
    i = start + 1
    while not re.match(r"^\s+deps:", lines[i]):
        if re.match(r"^  \S", lines[i]):
            raise ValueError(f"stage {stage}: no deps")
        i += 1
    if "[" in lines[i]:
        j = i
        while "]" not in lines[j]:
            j += 1
        return i, j + 1, True
    indent = len(lines[i]) - len(lines[i].lstrip())
    j = i + 1
    while j < len(lines) and (not lines[j].strip() or lines[j].lstrip().startswith("- ")
                              and len(lines[j]) - len(lines[j].lstrip()) > indent):
        j += 1
    while not lines[j - 1].strip():
        j -= 1
    return i, j, False


def _flow_item(dep: str) -> str:
    return f"'{dep}'" if any(c in dep for c in "{}[],#") else dep


def rewrite(text: str) -> tuple[str, dict[str, tuple[list[str], list[str]]]]:
    """dvc.yaml's text with every stage's code deps replaced by :func:`closure_deps` (the other deps kept, in
    their order, after them; a block list keeps its items' comments), and per stage (added, removed)."""
    lines = text.split("\n")
    changes = {}
    for stage, st in _stages(text).items():
        want = closure_deps(st["module"], st["target"])
        i, j, flow = _deps_span(lines, stage)
        have = st["deps"]
        added = [d for d in want if d not in have]
        removed = [d for d in have if _is_code_dep(d.rstrip("/")) and d.rstrip("/") not in want]
        if added or removed or [d for d in have if _is_code_dep(d)] != want:
            changes[stage] = (added, removed)
        rest = [d for d in have if not _is_code_dep(d.rstrip("/"))]
        head = lines[i][: lines[i].index("deps:") + len("deps:")]
        if flow:
            pad = " " * (len(head) - len("deps:") + 6)
            out, cur = [], head + " ["
            items = [_flow_item(d) for d in want + rest]
            for k, item in enumerate(items):
                piece = item + ("]" if k == len(items) - 1 else ",")
                if len(cur) + 1 + len(piece) > 115 and not cur.endswith("["):
                    out.append(cur)
                    cur = pad + piece
                else:
                    cur = cur + ("" if cur.endswith("[") else " ") + piece
            out.append(cur)
        else:
            kept = {}
            for ln in lines[i + 1:j]:
                item = ln.strip()[2:].split(" #")[0].strip()
                kept[item] = ln
            ind = " " * (len(lines[i + 1]) - len(lines[i + 1].lstrip()))
            out = [head] + [kept.get(d, f"{ind}- {d}") for d in want + rest]
        lines[i:j] = out
    return "\n".join(lines), changes


def main(argv: list[str] | None = None) -> int:
    import sys
    args = sys.argv[1:] if argv is None else argv
    path = ROOT / "dvc.yaml"
    new, changes = rewrite(path.read_text(encoding="utf-8"))
    for stage, st in STAGES.items():
        print(f"{stage}: {', '.join(closure_deps(st['module'], st['target']))}")
        if stage in changes:
            added, removed = changes[stage]
            print(f"  dvc.yaml differs: add {added or '-'}; remove {removed or '-'}")
    if "--write" in args:
        path.write_text(new, encoding="utf-8")
        print(f"rewrote the code deps of {len(changes)} stages in {path}" if changes else "dvc.yaml unchanged")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
