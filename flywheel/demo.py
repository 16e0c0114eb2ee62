"""The demo: everything Flywheel can do so far, end to end on generated data."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flywheel.cli.formatting import describe_version, human_bytes
from flywheel.config import CONFIG_FILE, load_config
from flywheel.samples import SampleSpec, create_sample_dataset, quiet_native_stderr
from flywheel.store.add import add_dataset
from flywheel.store.export import export_version
from flywheel.store.records import Version
from flywheel.store.store import Store
from flywheel.store.tag import tag_version
from flywheel.store.verify import verify
from flywheel.workspace import init_workspace

if TYPE_CHECKING:
    from flywheel.rig.evaluate import EvalReport

Log = Callable[[str], None]


def run_demo(directory: Path | None, *, log: Log = print, progress: bool = True) -> dict[str, Any]:
    """Run the demo in `directory` (a workspace, created if needed) or in a temporary one."""
    if directory is not None:
        return _run(Path(directory).absolute(), log=log, progress=progress)
    with tempfile.TemporaryDirectory(prefix="flywheel-demo-") as scratch:
        return _run(Path(scratch) / "workspace", log=log, progress=progress)


def _register_samples(store: Store, folders: dict[str, Path], *, log: Log) -> tuple[Version, Version, Version]:
    log("== registering versions")
    lstm = add_dataset(store, "D_lstm", folders["D_lstm"], message="force-control sample", user="demo").version
    uni1 = add_dataset(store, "D_uni", folders["D_uni-1"], message="first shared-autonomy batch",
                       tags=["baseline"], user="demo").version
    uni2 = add_dataset(store, "D_uni", folders["D_uni-2"], message="second batch", user="demo").version
    for version in (lstm, uni1, uni2):
        log(f"   added {version.key} ({version.id[:12]}): {version.summary.episodes} episodes, {version.summary.frames} frames")
    again = add_dataset(store, "D_uni", folders["D_uni-1"], user="demo")
    log(f"   adding the first batch again: {'new version' if again.created else f'unchanged, still {again.version.key}'}")
    tag_version(store, "D_uni@v2", "latest-good")
    return lstm, uni1, uni2


def _record_samples(sources: Path, *, log: Log) -> dict[str, Path]:
    """The small LeRobot datasets the tour registers, written afresh under `sources`."""
    shutil.rmtree(sources, ignore_errors=True)
    specs = {
        "D_lstm": SampleSpec(episodes=3, frames_per_episode=20, seed=1, cameras=("wrist",)),
        "D_uni-1": SampleSpec(episodes=2, frames_per_episode=12, seed=2, cameras=("left", "wrist")),
        "D_uni-2": SampleSpec(episodes=3, frames_per_episode=12, seed=3, cameras=("left", "wrist")),
        "D_orient": SampleSpec(episodes=2, frames_per_episode=10, seed=4, cameras=("left", "wrist")),
    }
    log("== recording sample LeRobot v3.0 datasets (data contract of DESIGN.md §3)")
    with quiet_native_stderr():
        return {label: create_sample_dataset(sources / label, spec, repo_id=f"demo/{label}") for label, spec in specs.items()}


def _run(workspace: Path, *, log: Log, progress: bool) -> dict[str, Any]:
    if not (workspace / CONFIG_FILE).exists():
        init_workspace(workspace)
        log(f"== created workspace {workspace}")
    else:
        log(f"== using workspace {workspace}")
    config = load_config(workspace, env={})
    sources = workspace / ".demo-sources"
    folders = _record_samples(sources, log=log)
    with Store.of_workspace(config, progress=progress) as store:
        lstm, uni1, uni2 = _register_samples(store, folders, log=log)
        log("\n== flywheel datasets show D_uni@baseline")
        log(describe_version(store.resolve("D_uni@baseline"), store.path(uni1)))
        log("\n== flywheel datasets log D_uni")
        for version in reversed(store.versions("D_uni")):
            log(f"   {version.key.label}  {version.id[:12]}  {version.lineage.operation}  {version.lineage.message}  {list(version.tags)}")
        report = verify(store)
        log(f"\n== flywheel datasets verify: {len(report.versions)} versions, {report.files} files, "
            f"{'ok' if report.ok else report.problems}")
        exported = export_version(store, "D_uni@latest-good", workspace / ".demo-export")
        frames = _load_with_lerobot(store.path(uni2), exported)
        log(f"== LeRobotDataset loads {uni2.key} from the store and its export: {frames} frames each, identical")
        restated = _statistics_tour(store, uni1, log=log)
        algebra = _algebra_tour(store, folders["D_orient"], log=log)
        imported = _import_tour(store, sources, log=log)
        converted = _legacy_tour(store, folders["D_lstm"], sources, log=log)
        collected = _rig_tour(store, log=log)
        policy = _train_tour(store, config.policies_root, log=log)
        evaluated = _closed_loop_tour(store, config.policies_root, workspace / "eval", log=log)
        turned = _corrective_tour(store, config.policies_root, evaluated["policy"], workspace / "eval", log=log)
        corrected = turned["corrected"]
        _lineage_tour(store, config.policies_root, corrected[-1], log=log)
        shared = _share_tour(store, workspace / "team-store", corrected[-1], log=log)
        repaired = _repair_tour(store, workspace / "team-store", corrected[-1], log=log)
        logical = sum(v.bytes for v in store.versions())
        physical = sum(p.stat().st_size for p in store.layout.objects.rglob("*") if p.is_file())
        log(f"== store holds {human_bytes(logical)} of versions in {human_bytes(physical)} of distinct files")
    shutil.rmtree(sources, ignore_errors=True)
    shutil.rmtree(exported, ignore_errors=True)
    return {
        "workspace": str(workspace),
        "versions": [str(v.key) for v in (lstm, uni1, uni2)],
        "restated": restated,
        "derived": algebra,
        "imported": imported,
        "converted": converted,
        "collected": collected,
        "policy": policy,
        "evaluated": evaluated,
        "corrected": corrected,
        "iterated": turned,
        "shared": shared,
        "repaired": repaired,
        "verify_ok": report.ok and shared["verify_ok"] and repaired["verify_ok"],
        "result": "ok" if report.ok and shared["verify_ok"] and repaired["verify_ok"] else "verify failed",
    }


def _statistics_tour(store: Store, added: Version, *, log: Log) -> dict[str, Any]:
    """`datasets verify --stats` on a folder LeRobot wrote, and `restat` writing its frames' own statistics."""
    from flywheel.algebra.restat import restat_version
    from flywheel.algebra.stats_audit import audit_stats

    found = audit_stats(store, added).groups()
    restated = restat_version(store, str(added.key), into="D_uni_restat", user="demo").version
    ok = audit_stats(store, restated).ok
    said = "; ".join(f"{g.where}: {g.stat} off its frames' for {g.features} feature(s)" for g in found) or "ok"
    why = " (LeRobot averages its episodes' quantiles)" if any(g.stat.startswith("q") for g in found) else ""
    outcome = "every statistic its frames'" if ok else "statistics still off"
    log(f"== flywheel datasets verify --stats {added.key}: {said}{why}\n"
        f"== flywheel restat {added.key} --into D_uni_restat: {restated.key}, {outcome}")
    return {"found": [f"{g.where}: {g.describe()}" for g in found], "restated": str(restated.key), "ok": ok}


def _algebra_tour(store: Store, orient_source: Path, *, log: Log) -> list[str]:
    """Episode metadata, merge, filter and diff: the union the flywheel retrains on each iteration."""
    from flywheel.algebra.diff import diff_versions
    from flywheel.algebra.episodes import set_metadata
    from flywheel.algebra.filter import filter_version
    from flywheel.algebra.merge import merge_versions

    orient = add_dataset(store, "D_orient", orient_source, message="orientation recoveries", user="demo").version
    set_metadata(store, "D_orient", episodes=[0, 1], values={"mode": "corrective", "success": True}, user="demo")
    labelled = set_metadata(store, "D_uni", episodes=[0, 2], values={"mode": "shared-autonomy", "success": True},
                            user="demo").version
    set_metadata(store, "D_uni", episodes=[1], values={"mode": "shared-autonomy", "success": False}, user="demo")
    log(f"\n== flywheel episodes set: labelled {labelled.key} and {orient.name} (success, mode)")
    merged = merge_versions(store, ["D_uni", "D_orient", "D_uni"], into="D_uni_orient", user="demo",
                            message="iteration 1 training set: D_uni + D_orient")
    union = merged.commit.version
    log(f"== flywheel merge D_uni D_orient D_uni --into D_uni_orient: {union.key}, {union.summary.episodes} episodes "
        f"({len(merged.skipped)} duplicate episodes kept once); parents {', '.join(str(p.key) for p in union.parents)}")
    kept = filter_version(store, "D_uni_orient", where="success == true", into="D_uni_orient_ok", user="demo").version
    log(f"== flywheel filter D_uni_orient --where 'success == true': {kept.key}, {kept.summary.episodes} episodes")
    report = diff_versions(store, "D_uni_orient", "D_uni_orient_ok")
    log(f"== flywheel diff: {report.common} in common, {len(report.removed)} removed, {len(report.added)} added")
    return [str(union.key), str(kept.key)]


def _import_tour(store: Store, scratch: Path, *, log: Log) -> str:
    """Write an MCAP recording with the real writer, inspect it and import it as D_real."""
    from flywheel.importers.info import recording_info
    from flywheel.importers.mapping import load_mapping
    from flywheel.importers.run import import_recordings
    from flywheel.sample_recordings import sample_mapping, write_mcap

    recording = write_mcap(scratch / "run_001.mcap")
    mapping_path = scratch / "ur3e_xhand.toml"
    mapping_path.write_text(sample_mapping())
    info = recording_info(recording)
    log(f"\n== flywheel bag info {recording.name}: {sum(t.count for t in info.topics)} messages on "
        f"{len(info.topics)} topics over {(info.end_ns - info.start_ns) / 1e9:.2f} s")
    with quiet_native_stderr():
        report = import_recordings(store, [str(recording)], load_mapping(mapping_path), into="D_real", user="demo")
    version = report.commit.version
    log(f"== flywheel import {recording.name} --mapping {mapping_path.name} --into D_real: {version.key}, "
        f"{version.summary.frames} frames at {version.summary.fps:g} fps, features "
        f"{', '.join(k for k in version.summary.features if k.startswith('observation'))}")
    return str(version.key)


def _legacy_tour(store: Store, recorded: Path, scratch: Path, *, log: Log) -> dict[str, Any]:
    """`datasets add` of a LeRobot v2.1 folder (what LeRobot before 0.4 recorded): LeRobot's converter turns it
    into v3.0 on the way in; `restat` then writes the quantiles v2.1 never kept."""
    from flywheel.algebra.restat import restat_version
    from flywheel.algebra.stats_check import quantiles_missing
    from flywheel.sample_legacy import write_v21_dataset

    with quiet_native_stderr():
        legacy = write_v21_dataset(recorded, scratch / "D_old-v21")
    version = add_dataset(store, "D_old", legacy, message="recorded with LeRobot 0.3", user="demo").version
    files = sum(1 for path in legacy.rglob("*") if path.is_file())
    log(f"\n== flywheel datasets add D_old {legacy.name}: a LeRobot v2.1 folder ({files} files, one data and one "
        f"video file per episode) converted by LeRobot's converter into {version.key}: {version.summary.episodes} "
        f"episodes, {version.summary.frames} frames, v3.0")
    missing = quantiles_missing(store, version)
    restated = restat_version(store, str(version.key), into="D_old", message="quantiles", user="demo").version
    log(f"   its stats.json has no quantiles for {len(missing)} features (v2.1 kept none); flywheel restat wrote "
        f"{restated.key} with the frames' own ({len(quantiles_missing(store, restated))} left without)")
    return {"version": str(version.key), "without_quantiles": missing, "restated": str(restated.key)}


def _rig_tour(store: Store, *, log: Log) -> str:
    """A short scripted shared-autonomy session in the PyBullet rig: the operator drives, the copilot grasps."""
    from flywheel.rig.session import CollectRequest, collect

    with quiet_native_stderr((1, 2)):
        report = collect(store, CollectRequest(mode="shared-autonomy", episodes=1, into="D_uni_rig", resolution=64,
                                               renderer="tiny", user="demo", message="demo session"))
    s, version = report.summary(), report.commit.version
    log(f"\n== flywheel collect --mode shared-autonomy --episodes 1 --into D_uni_rig: {version.key}, "
        f"{s['successes']}/{s['episodes']} placed in the box, {s['frames']} frames, {s['frames_per_second']:.1f} "
        f"frames/s ({s['renderer']} renderer)")
    return str(version.key)


def _train_tour(store: Store, policies: Path, *, log: Log) -> str:
    """A short training run of the blind LSTM copilot on D_lstm, registered with its card."""
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.train.run import TrainSettings, train

    version = train(store, PolicyRegistry(policies), "lstm", ["D_lstm"], into="lstm_copilot", user="demo",
                    settings=TrainSettings(steps=20, batch_size=4, seed=0))
    losses = version.card["losses"]
    log(f"\n== flywheel train lstm --data D_lstm --into lstm_copilot --steps 20: {version.label}, loss "
        f"{losses['train_first']:.3f} -> {losses['train_last']:.3f}, trained on {version.card['datasets'][0]['ref']}")
    return version.label


def _closed_loop_tour(store: Store, policies: Path, reports: Path, *, log: Log) -> dict[str, Any]:
    """The loop closed: a short uni-ahfe run on the rig session, then one closed-loop trial in the rig."""
    from flywheel.policies.registry import PolicyRegistry
    from flywheel.rig.evaluate import EvalRequest, evaluate
    from flywheel.train.run import TrainSettings, train

    version = train(store, PolicyRegistry(policies), "uni-ahfe", ["D_uni_rig"], into="pi_uni", user="demo",
                    settings=TrainSettings(steps=30, batch_size=8, seed=0))
    losses = version.card["losses"]
    log(f"\n== flywheel train uni-ahfe --data D_uni_rig --into pi_uni --steps 30: {version.label}, loss "
        f"{losses['train_first']:.3f} -> {losses['train_last']:.3f} (L_main {losses['l_main_last']:.3f}, "
        f"L_arm {losses['l_arm_last']:.3f}, L_hand {losses['l_hand_last']:.3f})")
    with quiet_native_stderr((1, 2)):
        report = evaluate(EvalRequest(policy=version.label, policies=str(policies), trials=1, seed=10_000,
                                      renderer="tiny", max_seconds=3.0))
    trial = report.trials[0]
    log(f"== flywheel eval {version.label} --trials 1 --max-seconds 3: {report.successes}/1 ({trial.reason}; "
        f"30 steps of training are a smoke test, not a policy)")
    written = _report_tour(report, reports, log=log)
    return {"policy": version.label, "trials": len(report.trials), "successes": report.successes, "report": written}


def _corrective_tour(store: Store, policies: Path, policy: str, reports: Path, *, log: Log) -> dict[str, Any]:
    """One turn of the loop with `flywheel iterate`: a corrective episode (the policy drives, the scripted
    corrector takes over), D_uni ∪ D^(1), π^(2) trained afresh on it, both iterations evaluated and compared."""
    from flywheel.iteration import IterationRequest, iterate
    from flywheel.policies.registry import PolicyRegistry

    spec = reports / "demo-benchmark.toml"
    spec.write_text('description = "the demo\'s one short trial"\ntrials = 1\nseed = 10000\nmax_seconds = 3.0\n',
                    encoding="utf-8")
    request = IterationRequest(policy=policy, benchmark=str(spec), episodes=1, takeover_after=2.0, corrections="D_corr",
                               union="D_uni_1", renderer="tiny", user="demo")
    log(f"\n== flywheel iterate {policy} --benchmark {spec.name} --episodes 1 --takeover-after 2 "
        "--corrections D_corr --into D_uni_1")
    stages: list[str] = []
    with quiet_native_stderr((1, 2)):  # pybullet's notes on 1: the stage lines are shown once it is done
        turn = iterate(store, PolicyRegistry(policies), request, log=stages.append)
    for line in stages:
        log(f"   {line}")
    session = store.resolve(turn.done["collect"]["version"])
    meta = store.catalog.episodes(session.key)[-1].metadata
    log(f"== {session.key}: a {meta['mode']} episode ({meta['takeover'] or 'no takeover'}); failure frames "
        f"{meta['failure_frames']}, recovery frames {meta['recovery_frames']}, success {meta['success']}")
    picture = _episode_picture(store, str(session.key), reports, log=log)
    merged, report = turn.done["merge"], turn.done["report"]
    log(f"== {merged['version']}: {merged['episodes']} episodes, on which {turn.done['train']['policy']} was trained "
        f"from a fresh start; {policy} {report['successes'][0]}/{report['trials']} -> "
        f"{turn.done['train']['policy']} {report['successes'][1]}/{report['trials']}; {report['markdown']}")
    return {"corrected": [str(session.key), merged["version"]], "policy": turn.done["train"]["policy"],
            "report": report["markdown"], "record": str(turn.state_path), "episode_svg": picture}


def _episode_picture(store: Store, reference: str, folder: Path, *, log: Log) -> str:
    """`flywheel episodes show REF --episode 0 --svg FILE`: where the corrector took over, drawn for review."""
    from flywheel.algebra.episode_view import checked_plot_features, episode_frames, episode_signals, episode_view
    from flywheel.episode_plot import episode_svg

    view = episode_view(store, reference, episode=0)
    signals = episode_signals(view, checked_plot_features(view, ["observation.state", "action", "observation.grip"]))
    target = folder / "D_corr-episode-0.svg"
    target.write_text(episode_svg(view, signals, episode_frames(view, count=6)), encoding="utf-8")
    spans = ", ".join(f"{start}:{end}" for start, end in view.interventions or ()) or "none"
    log(f"== flywheel episodes show {reference} --episode 0 --svg {target.name}: intervention frames {spans}, "
        "drawn with the cameras and the arm's and hand's joints")
    return str(target)


def _lineage_tour(store: Store, policies: Path, reference: str, *, log: Log) -> None:
    """The loop as a tree: the training set, the sessions in it, the policy that collected one, its data."""
    from flywheel.lineage import lineage
    from flywheel.policies.registry import PolicyRegistry

    log(f"== flywheel datasets lineage {reference}")
    for line in lineage(store, PolicyRegistry(policies), reference).lines():
        log(f"   {line}")


def _share_tour(store: Store, team: Path, reference: str, *, log: Log) -> dict[str, Any]:
    """The next training set pushed to a team store (as to a shared mount), with the history it came from."""
    from flywheel.store.transfer import open_remote, transfer

    shutil.rmtree(team, ignore_errors=True)
    with open_remote(team, create=True) as remote:
        report = transfer(store, remote, [reference])
        checked = verify(remote)
    log(f"\n== flywheel datasets push {reference} --to {team.name}: {len(report.copied)} versions (it and its "
        f"ancestors), {human_bytes(report.bytes_copied)} copied, {human_bytes(report.bytes_linked)} shared; "
        f"verify there: {'ok' if checked.ok else checked.problems}")
    return {"store": str(team), "copied": [str(key) for key in report.copied], "verify_ok": checked.ok}


def _repair_tour(store: Store, team: Path, reference: str, *, log: Log) -> dict[str, Any]:
    """A video of `reference` damaged through its hard link (as a root process can), found by verify in every
    version sharing it, and restored from the team store."""
    import os

    from flywheel.store.repair import repair
    from flywheel.store.transfer import open_remote

    version = store.resolve(reference)
    entry = next(e for e in store.catalog.files(version.key) if e.path.startswith("videos/"))
    damaged = store.path(version) / entry.path
    os.chmod(damaged, 0o644)
    with open(damaged, "r+b") as stream:
        stream.seek(entry.size // 2)
        stream.write(b"\0" * 16)
    found = verify(store).problems
    with open_remote(team, create=False) as remote:
        report = repair(store, donor=remote)
    restored = sum(len(r.files) for r in report.restored)
    after = verify(store)
    log(f"\n== a video of {reference} overwritten through its link: verify finds {len(found)} damaged version "
        f"file(s); flywheel datasets repair --from {team.name}: {restored} restored; verify: "
        f"{'ok' if after.ok else after.problems}")
    return {"damaged": len(found), "restored": restored, "verify_ok": after.ok}


def _report_tour(report: "EvalReport", folder: Path, *, log: Log) -> str:
    """The evaluation written as `flywheel eval --report` does, and turned into a CI page by `flywheel report`."""
    from flywheel.report import compare_reports
    from flywheel.report_render import render

    folder.mkdir(parents=True, exist_ok=True)
    evaluation = folder / "pi_uni.json"
    report.write(evaluation)
    comparison = compare_reports([evaluation])
    page = folder / "report.md"
    page.write_text(render("markdown", comparison), encoding="utf-8")
    trained_on = ", ".join(comparison.iterations[0].trained_on)
    log(f"== flywheel report {evaluation.name} --markdown {page.name}: {page} (trained on {trained_on})")
    return str(page)


def _load_with_lerobot(stored: Path, exported: Path) -> int:
    """Load both folders with LeRobotDataset and check they yield the same frames."""
    import warnings

    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    warnings.filterwarnings("ignore", message="The video decoding and encoding capabilities of torchvision")

    first = LeRobotDataset("demo/D_uni", root=stored, video_backend="pyav")
    second = LeRobotDataset("demo/D_uni", root=exported, video_backend="pyav")
    if len(first) != len(second):
        raise AssertionError(f"{stored} and {exported} differ in length")
    for index in (0, len(first) - 1):
        a, b = first[index], second[index]
        for key, value in a.items():
            if isinstance(value, torch.Tensor) and not torch.equal(value, b[key]):
                raise AssertionError(f"frame {index} feature {key} differs between {stored} and {exported}")
    return len(first)
