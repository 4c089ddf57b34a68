"""The bad-input corpus (issue 13): every command x every class of bad input.

Each case runs one command in a fresh folder holding copies of small, valid inputs (made once
per session from a few frames of CMU subject 35) plus broken ones, and asserts: the exit code,
exactly one message line, no traceback, no new file (temporary files included) and every
input byte-identical.  Classes: missing / empty / truncated / random files, a folder where a
file is expected, the wrong kind of file, ``--out`` = an input (also through a symlink), an
output whose parent is a file, an output that is a folder, a bad output suffix, out-of-range
option values (usage errors, exit 2).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app

runner = CliRunner()

H36M = "h36m-camera-parameters.json"


def _ok(args, cwd):
    old = os.getcwd()
    os.chdir(cwd)
    try:
        r = runner.invoke(app, args)
    finally:
        os.chdir(old)
    assert r.exit_code == 0, (args, r.output)


@pytest.fixture(scope="session")
def base(data, tmp_path_factory) -> Path:
    """A folder of tiny valid inputs and broken files (relative names used by the cases)."""
    d = tmp_path_factory.mktemp("corpus_base")
    shutil.copy(data / "cameras" / H36M, d / "rig.json")
    shutil.copy(data / "pose2sim-demo" / "calibration.toml", d / "rig.toml")
    # two cameras of 3 OpenPose frames each
    for cam in ("cam01_json", "cam02_json"):
        src = data / "pose2sim-demo" / "openpose-body25b" / cam
        (d / "op" / cam).mkdir(parents=True)
        for f in sorted(src.iterdir())[:3]:
            shutil.copy(f, d / "op" / cam / f.name)
    # a 40-frame BVH
    lines = (data / "cmu-bvh" / "131_01.bvh").read_text().splitlines()
    k = lines.index("MOTION")
    (d / "m.bvh").write_text(
        "\n".join(lines[:k] + ["MOTION", "Frames: 40", lines[k + 2]] + lines[k + 3 : k + 43]) + "\n"
    )
    _ok(["import-mocap", str(data / "cmu-asfamc" / "35"), "--out", "poses.h5"], d)
    _ok(["simulate", "poses.h5", "--rig", "rig.json", "--stride", "6", "--out", "pred.npz"], d)
    _ok(["fit-prior", "poses.h5", "--out", "prior.h5"], d)
    _ok(["triangulate", "pred.npz", "--method", "at", "--backend", "numpy", "--out", "p3.npz"], d)
    _ok(["score", "p3.npz", "--gt", "pred.npz", "--prior", "prior.h5", "--json", "rep.json"], d)
    _ok(
        [
            "refine",
            "make-heatmaps",
            "pred.npz",
            "--size",
            "16",
            "--channels",
            "0",
            "--max-frames",
            "4",
            "--out",
            "heat.npz",
        ],
        d,
    )
    shutil.copy(d / "rep.json", d / "rep.md")  # a report whose name a board could take
    raw = (d / "pred.npz").read_bytes()
    for sfx in ("npz", "h5", "json", "bvh", "pt", "toml"):
        (d / f"empty.{sfx}").write_bytes(b"")
        (d / f"random.{sfx}").write_bytes(os.urandom(3000))
    (d / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    (d / "trunc.h5").write_bytes((d / "poses.h5").read_bytes()[:2000])
    (d / "trunc.json").write_text((d / "rep.json").read_text()[:500])
    (d / "adir.npz").mkdir()
    (d / "adir.json").mkdir()
    (d / "emptydir").mkdir()
    (d / "afile").write_text("a file, not a folder\n")
    (d / "outdir.npz").mkdir()
    (d / "outdir.json").mkdir()
    (d / "outdir.csv").mkdir()
    (d / "outdir.md").mkdir()
    (d / "outdir.h5").mkdir()
    (d / "outdir.trc").mkdir()
    (d / "outdir.pt").mkdir()
    for name in ("random2.json", "empty2.json", "trunc2.json"):  # the second camera of an MMPose pair
        shutil.copy(d / name.replace("2", ""), d / name)
    (d / "a.csv").write_text("scorer,DLC\nbodyparts,nose\ncoords,x\n0,1.0\n")
    (d / "b.csv").write_text("scorer,DLC\nbodyparts,nose\ncoords,x\n0,1.0\n")
    (d / "link.npz").symlink_to("pred.npz")
    (d / "link.h5").symlink_to("poses.h5")
    return d


def _snapshot(root: Path) -> dict:
    out = {}
    for p in sorted(root.rglob("*")):
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = "link:" + os.readlink(p)
        elif p.is_dir():
            out[rel] = "dir"
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def _message_lines(text: str) -> list[str]:
    """The lines that carry a message: a usage error's box counts as one (its Usage: and Try
    lines left out)."""
    keep, in_box = [], False
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("╭"):
            in_box = True
            keep.append("")
            continue
        if s.startswith("╰"):
            in_box = False
            continue
        if in_box:
            keep[-1] = (keep[-1] + " " + s.strip("│").strip()).strip()
            continue
        if not s or s.startswith(("Usage:", "Try '")):
            continue
        keep.append(s)
    return keep


# (id, argv, exit code); names are files in the base folder
M, T = "missing.npz", "t.npz"
CASES = []


def case(cid, argv, code):
    CASES.append(pytest.param(argv.split(), code, id=cid))


def file_classes(cmd, fmt, rest, sfx="npz", wrong=None, code=1):
    """missing / empty / truncated / random / folder / wrong kind, for the input slot ``{}``."""
    files = {"missing": f"missing.{sfx}", "empty": f"empty.{sfx}", "random": f"random.{sfx}", "dir": f"adir.{sfx}"}
    if sfx in ("npz", "h5", "json"):
        files["trunc"] = f"trunc.{sfx}"
    if sfx == "h5":
        files["dir"] = "adir.npz"
    if wrong:
        files["wrongkind"] = wrong
    for k, f in files.items():
        case(f"{cmd}-{k}", f"{fmt.format(f)} {rest}".strip(), code)


# ---------------------------------------------------------------- import-mocap
file_classes("import-mocap", "import-mocap {}", "--out o.h5", sfx="bvh")
case("import-mocap-emptydir", "import-mocap emptydir --out o.h5", 1)
case("import-mocap-out-is-input", "import-mocap poses.h5 --out poses.h5", 1)
case("import-mocap-out-link-input", "import-mocap poses.h5 --out link.h5", 1)
case("import-mocap-out-parent-file", "import-mocap m.bvh --out afile/o.h5", 1)
case("import-mocap-out-dir", "import-mocap m.bvh --out outdir.h5", 1)
case("import-mocap-out-suffix", "import-mocap m.bvh --out o.txt", 1)
for v in ("--fps 0", "--fps -5", "--source-fps 0", "--source-fps -1", "--format xyz", "--units furlong"):
    case(f"import-mocap-opt{v}", f"import-mocap m.bvh --out o.h5 {v}", 2)

# ---------------------------------------------------------------- fit-prior
file_classes("fit-prior", "fit-prior {}", "--out o.h5", sfx="h5", wrong="pred.npz")
case("fit-prior-out-is-input", "fit-prior poses.h5 --out poses.h5", 1)
case("fit-prior-out-is-input-dotted", "fit-prior poses.h5 --out ./poses.h5", 1)
case("fit-prior-out-link-input", "fit-prior poses.h5 --out link.h5", 1)
case("fit-prior-out-parent-file", "fit-prior poses.h5 --out afile/o.h5", 1)
case("fit-prior-out-dir", "fit-prior poses.h5 --out outdir.h5", 1)
case("fit-prior-out-suffix", "fit-prior poses.h5 --out o.npz", 1)
for v in ("--chunk-size 0", "--chunk-size -1", "--dims 0,0,0", "--hops a", "--lambdas x", "--up q", "--skeleton nope"):
    case(f"fit-prior-opt{v}", f"fit-prior poses.h5 --out o.h5 {v}", 2)

# ---------------------------------------------------------------- simulate
SIM = "--rig rig.json --out o.npz"
file_classes("simulate", "simulate {}", SIM, sfx="h5", wrong="pred.npz")
file_classes("simulate-rig", "simulate poses.h5 --rig {}", "--out o.npz", sfx="json")
case("simulate-rig-toml-random", "simulate poses.h5 --rig random.toml --out o.npz", 1)
case("simulate-noise-missing", f"simulate poses.h5 {SIM} --noise missing.json", 2)  # neither a preset nor a file
case("simulate-noise-random", f"simulate poses.h5 {SIM} --noise random.json", 1)
case("simulate-out-is-input", "simulate poses.h5 --rig rig.json --out poses.h5", 1)
case("simulate-out-link-input", "simulate poses.h5 --rig rig.json --out link.h5", 1)
case("simulate-out-parent-file", "simulate poses.h5 --rig rig.json --out afile/o.npz", 1)
case("simulate-out-dir", "simulate poses.h5 --rig rig.json --out outdir.npz", 1)
case("simulate-out-suffix", "simulate poses.h5 --rig rig.json --out o.txt", 1)
for v in ("--stride 0", "--stride -2", "--seed -1", "--views a", "--up q", "--noise nonsense", "--convention nonsense"):
    case(f"simulate-opt{v}", f"simulate poses.h5 {SIM} {v}", 2)
# ranges that depend on an input file (the rig's cameras, subjects) are data errors
case("simulate-views-range", f"simulate poses.h5 {SIM} --views 9", 1)
case("simulate-subject", f"simulate poses.h5 {SIM} --subject S99", 1)

# ---------------------------------------------------------------- triangulate
TRI = f"--out {T} --method at --backend numpy"
file_classes("triangulate", "triangulate {}", TRI, wrong="poses.h5")
case("triangulate-out-is-input", "triangulate pred.npz --out pred.npz --method at", 1)
case("triangulate-out-is-input-dotted", "triangulate pred.npz --out ./pred.npz --method at", 1)
case("triangulate-out-link-input", "triangulate pred.npz --out link.npz --method at", 1)
case("triangulate-out-is-prior", "triangulate pred.npz --out prior.h5 --prior prior.h5", 1)
case("triangulate-out-parent-file", "triangulate pred.npz --out afile/t.npz --method at", 1)
case("triangulate-out-parent-file-deep", "triangulate pred.npz --out afile/x/y/t.npz --method at", 1)
case("triangulate-out-dir", "triangulate pred.npz --out outdir.npz --method at", 1)
case("triangulate-out-suffix", "triangulate pred.npz --out t.xyz --method at", 1)
for pf in ("missing.h5", "empty.h5", "random.h5", "trunc.h5", "rep.json", "adir.npz"):
    case(f"triangulate-prior-{pf}", f"triangulate pred.npz --out {T} --prior {pf}", 1)
for v in (
    "--method zz",
    "--backend zz",
    "--min-views 0",
    "--min-views -1",
    "--lambdas a",
    "--lambdas -1,-1,-1",
    "--dims 0,0,0",
    "--hops a",
    "--smooth -1",
    "--smooth 1000",
    "--smooth-order 0",
    "--robust-scale x",
    "--robust-scale -1",
    "--threads -1",
    "--adapt-min-frames 0",
    "--ppca-beta -1",
    "--units km",
    "--format xyz",
    "--up q",
    "--rooting nope",
    "--normalization nope",
):
    case(f"triangulate-opt{v}", f"triangulate pred.npz --out {T} {v}", 2)
case("triangulate-json-missing-rig", f"triangulate op/cam01_json op/cam02_json --out {T}", 1)
case("triangulate-json-fps0", f"triangulate op/cam01_json op/cam02_json --rig rig.toml --out {T} --fps 0", 2)

# ---------------------------------------------------------------- convert openpose
CONV = "--rig rig.toml --out o.npz"
case("convert-missing-dir", f"convert openpose nothere {CONV}", 1)
case("convert-empty-dir", f"convert openpose emptydir emptydir {CONV}", 1)
case("convert-file-not-dir", f"convert openpose afile afile {CONV}", 1)
file_classes("convert-rig", "convert openpose op/cam01_json op/cam02_json --rig {}", "--out o.npz", sfx="toml")
case("convert-out-is-rig", "convert openpose op/cam01_json op/cam02_json --rig rig.toml --out rig.toml", 1)
case("convert-out-parent-file", "convert openpose op/cam01_json op/cam02_json --rig rig.toml --out afile/o.npz", 1)
case("convert-out-dir", "convert openpose op/cam01_json op/cam02_json --rig rig.toml --out outdir.npz", 1)
case("convert-out-is-cam-dir", "convert openpose op/cam01_json op/cam02_json --rig rig.toml --out op/cam01_json", 1)
for v in ("--fps 0", "--fps -1", "--min-confidence -1", "--min-confidence 2", "--keypoints nope", "--skeleton nope"):
    case(f"convert-opt{v}", f"convert openpose op/cam01_json op/cam02_json {CONV} {v}", 2)

# ---------------------------------------------------------------- export
file_classes("export", "export {}", "--out o.trc", wrong="pred.npz")
case("export-out-is-input", "export p3.npz --out p3.npz", 1)
case("export-out-link-input", "export pred.npz --out link.npz", 1)
case("export-out-parent-file", "export p3.npz --out afile/o.trc", 1)
case("export-out-dir", "export p3.npz --out outdir.trc", 1)
case("export-out-suffix", "export p3.npz --out o.xyz", 1)
for v in ("--format xyz", "--units km"):
    case(f"export-opt{v}", f"export p3.npz --out o.trc {v}", 2)

# ---------------------------------------------------------------- plot
file_classes("plot", "plot {}", "--out pics", wrong="pred.npz")
case("plot-out-is-file", "plot p3.npz --out afile", 1)
case("plot-out-is-input", "plot p3.npz --out p3.npz", 1)
case("plot-out-parent-file", "plot p3.npz --out afile/pics", 1)
for f in ("random.h5", "rep.json", "missing.h5"):
    case(f"plot-prior-{f}", f"plot p3.npz --out pics --prior {f}", 1)
for f in ("random.json", "missing.json", "trunc.json", "adir.json"):
    case(f"plot-report-{f}", f"plot p3.npz --out pics --report {f}", 1)
case("plot-gt-random", "plot p3.npz --out pics --gt random.npz", 1)
case("plot-preds2d-random", "plot p3.npz --out pics --preds2d random.npz", 1)
for v in ("--R -1", "--R 0", "--units km", "--max-reproj 0", "--frames zz"):
    case(f"plot-opt{v}", f"plot p3.npz --out pics {v}", 2)

# ---------------------------------------------------------------- score
SC = "--gt pred.npz --prior prior.h5"
file_classes("score", "score {}", SC, wrong="heat.npz")
file_classes("score-gt", "score p3.npz --prior prior.h5 --gt {}", "", wrong="heat.npz")
file_classes("score-prior", "score p3.npz --gt pred.npz --prior {}", "", sfx="h5")
case("score-preds2d-random", f"score p3.npz {SC} --preds2d random.npz", 1)
case("score-json-is-input", "score p3.npz --gt pred.npz --prior rep.json --json rep.json", 1)
case("score-json-csv-same", f"score p3.npz {SC} --json r.json --csv r.json", 1)
case("score-csv-parent-file", f"score p3.npz {SC} --json r.json --csv afile/r.csv", 1)
case("score-json-parent-file", f"score p3.npz {SC} --json afile/r.json --csv r.csv", 1)
case("score-json-dir", f"score p3.npz {SC} --json outdir.json", 1)
case("score-csv-dir", f"score p3.npz {SC} --csv outdir.csv", 1)
case("score-json-suffix", f"score p3.npz {SC} --json r.txt", 1)
for v in (
    "--R -1",
    "--R 0",
    "--pck-threshold -1",
    "--jdr-factor -1",
    "--pcp-alpha -1",
    "--head-size -1",
    "--by nope",
    "--pck-frame nope",
    "--bone-ref nope",
):
    case(f"score-opt{v}", f"score p3.npz {SC} {v}", 2)

# ---------------------------------------------------------------- validate
VA = "--method at --backend numpy"
file_classes("validate", "validate {}", VA, wrong="poses.h5")
case("validate-json-is-input", f"validate pred.npz {VA} --prior rep.json --json rep.json", 1)
case("validate-json-csv-same", f"validate pred.npz {VA} --json v.json --csv v.json", 1)
case("validate-csv-parent-file", f"validate pred.npz {VA} --json v.json --csv afile/v.csv", 1)
case("validate-json-dir", f"validate pred.npz {VA} --json outdir.json", 1)
case("validate-json-suffix", f"validate pred.npz {VA} --json v.txt", 1)
for v in ("--min-views 0", "--min-confidence -1", "--threads -1", "--backend zz", "--lambdas q"):
    case(f"validate-opt{v}", f"validate pred.npz --method at {v}", 2)
case("validate-method-bad", "validate pred.npz --method zz", 2)

# ---------------------------------------------------------------- check / leaderboard
file_classes("check", "check {}", "--max-mpjpe 100", sfx="json", wrong="pred.npz")
case("check-max-bad", "check rep.json --max-mpjpe abc", 2)
case("check-max-field-bad", "check rep.json --max mpjpe", 2)
case("check-share-as-percent", "check rep.json --min-ppp 0.2=80", 2)  # did you mean 0.80?
case("check-pck-as-percent", "check rep.json --min-pck 95", 2)
case("check-field-share-as-percent", "check rep.json --min pck@150=95", 2)
file_classes("leaderboard", "leaderboard {}", "", sfx="json", wrong="pred.npz")
case("leaderboard-out-is-input", "leaderboard rep.md --out rep.md", 1)
case("leaderboard-out-parent-file", "leaderboard rep.json --out afile/b.md", 1)
case("leaderboard-out-dir", "leaderboard rep.json --out outdir.md", 1)
case("leaderboard-out-suffix", "leaderboard rep.json --out b.txt", 1)
case("leaderboard-sort-bad", "leaderboard rep.json --sort nope", 2)

# ---------------------------------------------------------------- refine make-heatmaps / train / apply
MH = "--size 16 --channels 0 --max-frames 2 --out h.npz"
file_classes("make-heatmaps", "refine make-heatmaps {}", MH, wrong="poses.h5")
case("make-heatmaps-out-is-input", "refine make-heatmaps pred.npz --out pred.npz", 1)
case("make-heatmaps-out-link-input", "refine make-heatmaps pred.npz --out link.npz", 1)
case("make-heatmaps-out-parent-file", "refine make-heatmaps pred.npz --out afile/h.npz", 1)
case("make-heatmaps-out-dir", "refine make-heatmaps pred.npz --out outdir.npz", 1)
for v in (
    "--size 0",
    "--size -1",
    "--size 20000",
    "--sigma 0",
    "--sigma -1",
    "--channels -1",
    "--margin -1",
    "--feature-noise -1",
    "--heatmap-noise -1",
    "--stride 0",
    "--max-frames 0",
    "--seed -1",
):
    case(f"make-heatmaps-opt{v}", f"refine make-heatmaps pred.npz --out h.npz {v}", 2)
TR = "--out m.pt --epochs 1"
file_classes("train", "refine train {}", TR, wrong="pred.npz")
case("train-out-suffix", "refine train heat.npz --out m.npz", 1)
case("train-out-parent-file", "refine train heat.npz --out afile/m.pt", 1)
case("train-out-dir", "refine train heat.npz --out outdir.pt", 1)
case("train-checkpoint-is-out", "refine train heat.npz --out m.pt --checkpoint m.pt", 1)
for v in ("--epochs 0", "--batch-size 0", "--lr -1", "--threads -1", "--matching nope", "--views nope"):
    case(f"train-opt{v}", f"refine train heat.npz {TR} {v}", 2)
AP = "--model random.pt --out r.npz"
file_classes("apply", "refine apply {}", AP, wrong="pred.npz")
for f in ("missing.pt", "empty.pt", "random.pt", "outdir.pt"):
    case(f"apply-model-{f}", f"refine apply heat.npz --model {f} --out r.npz", 1)
case("apply-out-is-input", "refine apply heat.npz --model random.pt --out heat.npz", 1)
case("apply-out-parent-file", "refine apply heat.npz --model random.pt --out afile/r.npz", 1)
case("apply-out-dir", "refine apply heat.npz --model random.pt --out outdir.npz", 1)
for v in ("--batch-size 0", "--threads -1"):
    case(f"apply-opt{v}", f"refine apply heat.npz {AP} {v}", 2)

# ---------------------------------------------------------------- this session's inputs and commands
# triangulate --people (multi-person OpenPose folders, people files), sht options
file_classes("people", "triangulate {} --people", "--out o.npz", wrong="pred.npz")
case("people-no-rig", "triangulate op/cam01_json op/cam02_json --people --out o.npz", 1)
case("people-wrong-rig", "triangulate op/cam01_json op/cam02_json --people --rig rig.json --out o.npz", 1)
case("people-out-is-input", "triangulate pred.npz --people --out pred.npz", 1)
for v in ("--temporal-cutoff 0", "--temporal-cutoff 99", "--temporal-order 3", "--bone-weight -1", "--lag -1"):
    case(f"sht-opt{v}", f"triangulate pred.npz --method sht --out o.npz {v}", 2)
case("sht-opt-with-ht", "triangulate pred.npz --bone-weight 1 --out o.npz", 2)
# detector files given to triangulate directly
for f in ("random.json", "empty.json", "trunc.json"):
    case(f"triangulate-mmpose-{f}", f"triangulate {f} {f.replace('.json', '2.json')} --rig rig.toml --out o.npz", 1)
case("triangulate-dlc-no-map", "triangulate a.csv b.csv --rig rig.toml --out o.npz", 1)
case("triangulate-from-bad", "triangulate op/cam01_json op/cam02_json --rig rig.toml --from nope --out o.npz", 2)
# rig convert
file_classes("rig-convert", "rig convert {}", "--out o.toml", sfx="toml")
case("rig-convert-out-is-input", "rig convert rig.toml --out rig.toml", 1)
case("rig-convert-out-suffix", "rig convert rig.toml --out o.txt", 1)
# export to C3D
case("export-c3d-parent-file", "export p3.npz --out afile/x.c3d", 1)
case("export-c3d-format-mismatch", "export p3.npz --out x.trc --format c3d", 1)
# many inputs at once (--out-dir; ppp_toolkit/batch.py): the checks made before any input is run
OD = "--method at --backend numpy --out-dir od"
case("batch-out-and-out-dir", f"triangulate pred.npz --out {T} {OD}", 2)
case("batch-several-files-out", f"triangulate pred.npz p3.npz --out {T}", 2)
case("batch-pattern-out", f"triangulate *.npz --out {T}", 2)
case("batch-no-out", "triangulate pred.npz --method at", 2)
case("batch-videos", f"triangulate pred.npz --videos {OD}", 2)
case("batch-fps0", f"triangulate pred.npz {OD} --fps 0", 2)
case("batch-format", f"triangulate pred.npz {OD} --format xyz", 2)
case("batch-emptydir", f"triangulate emptydir {OD}", 1)
case("batch-nomatch", f"triangulate nothing*.npz {OD}", 1)
case("batch-missing", f"triangulate {M} {OD}", 1)
case("batch-out-dir-is-file", "triangulate pred.npz --out-dir afile", 1)
case("batch-out-dir-in-input", "triangulate op --rig rig.toml --out-dir op/x", 1)
case("batch-camera-folder", "triangulate op/cam01_json --rig rig.toml --out-dir od", 1)
case("batch-twice", "triangulate pred.npz ./pred.npz --out-dir od", 1)
case("batch-out-is-input", "triangulate pred.npz --out-dir .", 1)
case("batch-score-several", f"score p3.npz pred.npz {SC}", 2)
case("batch-score-json", f"score p3.npz {SC} --out-dir od --json r.json", 2)
case("batch-score-frames-csv", f"score p3.npz {SC} --frames-csv", 2)
case("batch-score-R", f"score p3.npz {SC} --out-dir od --R -1", 2)
case("batch-score-gt-missing", "score p3.npz --gt missing.npz --out-dir od", 1)
case("batch-score-out-dir-is-gt", "score p3.npz --gt pred.npz --out-dir pred.npz", 1)
case("batch-score-emptydir", f"score emptydir {SC} --out-dir od", 1)


@pytest.fixture
def work(base, tmp_path):
    d = tmp_path / "w"
    shutil.copytree(base, d, symlinks=True)
    return d


@pytest.mark.parametrize(("argv", "code"), CASES)
def test_bad_input(work, argv, code, monkeypatch):
    before = _snapshot(work)
    monkeypatch.chdir(work)
    r = runner.invoke(app, argv)
    out = r.output
    assert "Traceback" not in out and (r.exception is None or isinstance(r.exception, SystemExit)), (
        f"traceback: {r.exception!r}\n{out}"
    )
    lines = _message_lines(out)
    assert r.exit_code == code, f"exit {r.exit_code}, expected {code}: {lines}\n{out}"
    assert len(lines) == 1, f"expected one message line, got {len(lines)}:\n{out}"
    after = _snapshot(work)
    new = sorted(set(after) - set(before))
    assert not new, f"new files left behind: {new}"
    changed = sorted(k for k in before if after.get(k) != before[k])
    assert not changed, f"inputs changed: {changed}"


def test_corpus_size():
    assert len(CASES) >= 150


# ---------------------------------------------------------------- all outputs or none; SIGTERM
def test_score_outputs_all_or_none(work, monkeypatch):
    """A failure while writing the second output leaves neither (the first is not committed)."""
    from ppp_toolkit.metrics import workflow

    def boom(path, cols):
        from ppp_toolkit.io.atomic import atomic_path

        with atomic_path(path) as tmp:
            Path(tmp).write_text("half")
            raise OSError(28, "No space left on device", str(tmp))

    monkeypatch.setattr(workflow, "write_frames_csv", boom)
    monkeypatch.chdir(work)
    before = _snapshot(work)
    r = runner.invoke(
        app, ["score", "p3.npz", "--gt", "pred.npz", "--prior", "prior.h5", "--json", "new/p.json", "--csv", "r.csv"]
    )
    assert r.exit_code == 1, r.output
    lines = _message_lines(r.output)
    assert lines == ["error: r.csv: No space left on device"], r.output  # the user's path, not the temp file
    assert _snapshot(work) == before  # no p.json, no temp file, no 'new' folder


def test_plot_failure_leaves_no_folder(work, monkeypatch):
    monkeypatch.chdir(work)
    r = runner.invoke(app, ["plot", "p3.npz", "--out", "pics/deeper", "--prior", "random.h5"])
    assert r.exit_code == 1, r.output
    assert not (work / "pics").exists()


def test_sigterm_removes_temp_files(tmp_path):
    """SIGTERM during a write: no hidden temporary file stays behind (as with Ctrl-C)."""
    code = (
        "import os, sys, time\n"
        "from ppp_toolkit.io.atomic import atomic_path\n"
        "with atomic_path(sys.argv[1]) as tmp:\n"
        "    tmp.write_bytes(b'x' * 10)\n"
        "    print('ready', flush=True)\n"
        "    time.sleep(30)\n"
    )
    target = tmp_path / "out.npz"
    p = subprocess.Popen([sys.executable, "-c", code, str(target)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    assert len(list(tmp_path.iterdir())) == 1  # the temporary file exists
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=20)
    assert p.returncode == -signal.SIGTERM
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_is_130(work, monkeypatch):
    from ppp_toolkit.metrics import workflow

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(workflow, "load_inputs", interrupt)
    monkeypatch.chdir(work)
    r = runner.invoke(app, ["score", "p3.npz", "--json", "r.json"])
    assert r.exit_code == 130 and _message_lines(r.output) == ["error: interrupted"], r.output


def test_readme_exit_codes_table():
    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    table = text[text.index("## Exit codes") :].split("\n\n")[1]
    assert "| 130 |" in table and "| 2 |" in table


# ---------------------------------------------------------------- every numeric option of every command: -1 is a usage error
#: a valid command line per command (the option under test is appended)
VALID = {
    ("import-mocap",): "import-mocap m.bvh --out o.h5",
    ("fit-prior",): "fit-prior poses.h5 --out o.h5",
    ("simulate",): f"simulate poses.h5 {SIM}",
    ("triangulate",): "triangulate pred.npz --out t.npz --method at --backend numpy",
    ("convert", "openpose"): f"convert openpose op/cam01_json op/cam02_json {CONV}",
    ("export",): "export p3.npz --out o.trc",
    ("plot",): "plot p3.npz --out pics",
    ("score",): f"score p3.npz {SC}",
    ("validate",): "validate pred.npz --method at --backend numpy",
    ("refine", "make-heatmaps"): "refine make-heatmaps pred.npz --out h.npz",
    ("refine", "train"): "refine train heat.npz --out m.pt",
    ("refine", "apply"): "refine apply heat.npz --model random.pt --out r.npz",
    ("demo",): "demo",
}
#: options where a negative number is meaningful
NEGATIVE_OK: set = set()


def _numeric_options():
    import typer.main

    group = typer.main.get_command(app)
    out = []
    for path, argv in VALID.items():
        cmd = group
        for name in path:
            cmd = cmd.commands[name]
        for p in cmd.params:
            if getattr(p, "param_type_name", "") != "option" or not p.opts[0].startswith("--"):
                continue
            if p.opts[0] in NEGATIVE_OK or p.name in ("help",):
                continue
            ann = getattr(getattr(p, "type_descriptor", None), "annotation", None)
            args = getattr(ann, "__args__", ()) or (ann,)
            if int in args or float in args:
                out.append(pytest.param(f"{argv} {p.opts[0]} -1".split(), id=f"{' '.join(path)} {p.opts[0]} -1"))
    return out


@pytest.mark.parametrize("argv", _numeric_options())
def test_every_numeric_option_refuses_minus_one(work, argv, monkeypatch):
    before = _snapshot(work)
    monkeypatch.chdir(work)
    r = runner.invoke(app, argv)
    lines = _message_lines(r.output)
    assert r.exit_code == 2, f"exit {r.exit_code}: {lines[:3]}"
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    assert _snapshot(work) == before


# ---------------------------------------------------------------- the shared mechanisms, directly
def test_oserror_names_the_users_path_not_the_temp_file(work, monkeypatch):
    """A writer's error that names the hidden temporary file (h5py's style) shows the target."""
    from ppp_toolkit.io import formats

    def fail(path, *a, **k):
        from ppp_toolkit.io.atomic import atomic_path

        with atomic_path(path) as tmp:
            raise OSError(f"Unable to create file (unable to open file: name = '{tmp}', errno = 13)")

    monkeypatch.setattr(formats, "write_predictions", fail)
    monkeypatch.chdir(work)
    before = _snapshot(work)
    r = runner.invoke(app, ["simulate", "poses.h5", "--rig", "rig.json", "--out", "sub/im.h5", "--chunk-frames", "0"])
    assert r.exit_code == 1, r.output
    (line,) = _message_lines(r.output)
    assert "sub/im.h5" in line and ".im.h5." not in line, line
    assert _snapshot(work) == before  # no temp file, no 'sub' folder


def test_check_outputs_hard_link_and_twice(tmp_path):
    from ppp_toolkit.errors import InputError
    from ppp_toolkit.io.paths import check_outputs

    a = tmp_path / "a.npz"
    a.write_bytes(b"x")
    os.link(a, tmp_path / "hard.npz")
    with pytest.raises(InputError, match=r"^out .*hard.npz is also an input; choose another path$"):
        check_outputs({"out": tmp_path / "hard.npz"}, [a])
    with pytest.raises(InputError, match="is also the json_out output"):
        check_outputs({"json_out": tmp_path / "r.json", "csv_out": tmp_path / "." / "r.json"}, [a])
    check_outputs({"out": tmp_path / "new" / "deeper" / "b.npz", "none": None}, [a])  # fine: folders are created


def test_atomic_group_all_or_none(tmp_path):
    from ppp_toolkit.io.atomic import atomic_group, atomic_write_text

    (tmp_path / "old.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_group():
        atomic_write_text(tmp_path / "old.txt", "new")
        atomic_write_text(tmp_path / "d" / "b.txt", "b")
        raise RuntimeError
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"] and (tmp_path / "old.txt").read_text() == "old"
    with atomic_group():
        atomic_write_text(tmp_path / "old.txt", "new")
        atomic_write_text(tmp_path / "d" / "b.txt", "b")
        assert (tmp_path / "old.txt").read_text() == "old"  # committed only at the end
    assert (tmp_path / "old.txt").read_text() == "new" and (tmp_path / "d" / "b.txt").read_text() == "b"
