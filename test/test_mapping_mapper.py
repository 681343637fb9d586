"""The streaming mapper on synthetic chunks with exact ground truth: poses, map frame, map,
bad input (section 8), persistence, loop closure and a false loop."""
from __future__ import annotations

import json

import numpy as np
import pytest
from test_mapping_scenes import Scene  # noqa: E402  (test helper module)

from g3t_ros.eval.metrics import evaluate_trajectories
from g3t_ros.io.ply import read_ply
from g3t_ros.io.trajectory import read_tum_trajectory
from g3t_ros.mapping.frames import R_MAP_GRAV
from g3t_ros.mapping.map_assembly import MapAssembly, pack_xyzrgb
from g3t_ros.mapping.mapper import Mapper, MapperConfig

CFG = dict(align_stride=1, align_min_points=100)
PERTURB = dict(noise=0.005, scale=0.01, drift_yaw_deg=3.0, drift_t=0.05)


@pytest.fixture(scope="module")
def scene():
    return Scene(115)  # 6 chunks of 25 with overlap 7


def _run(chunks, **cfg):
    mapper = Mapper(MapperConfig(**{**CFG, **cfg}))
    reports = [mapper.add_chunk(c) for c in chunks]
    return mapper, reports


def test_exact_chunks_give_the_exact_trajectory_in_the_z_up_map_frame(scene):
    mapper, reports = _run(scene.chunks())
    assert all(r.accepted and not r.rejected and r.optimized == "isam2" for r in reports)
    assert [r.edges for r in reports[1:]] == [[(k, "sequential")] for k in range(5)]
    traj = mapper.trajectory()
    assert np.array_equal(traj.stamps_ns, scene.stamps)
    gt = scene.gt_map_trajectory()
    assert np.allclose(traj.T_world_cam, gt.T_world_cam, atol=1e-5)
    # the map frame: origin at the first camera, z up (gravity is +y in G = -z in map)
    assert np.allclose(traj.T_world_cam[0][:3, 3], 0, atol=1e-9)
    first_forward = traj.T_world_cam[0][:3, 2]
    assert abs(first_forward[2]) < 0.1 and first_forward[0] > 0.99  # looks along map x, level
    assert np.allclose(R_MAP_GRAV @ [0, 1, 0], [0, 0, -1])
    # map points lie on the room walls (exact chunks), expressed in the map frame
    xyz, rgb = mapper.map_cloud()
    assert xyz.dtype == np.float32 and rgb.dtype == np.uint8 and len(xyz) == len(rgb) > 1000
    st = mapper.stats
    assert (st["chunks"], st["edges"], st["segments"], st["loops_accepted"]) == (6, 5, 1, 0)


def test_gravity_mode_keeps_roll_and_pitch_zero_under_tilted_measurements(scene):
    mapper, _ = _run(scene.chunks({"tilt_deg": 2.0, "noise": 0.005}, seed=3), mode="ga")
    R0 = mapper.chunk_poses()[0][:3, :3]
    for T in mapper.chunk_poses().values():
        R = R0.T @ (T[:3, :3] / np.linalg.norm(T[:3, 0]))
        y = R[:, 1]
        assert np.arctan2(np.linalg.norm(np.cross(y, [0, 1, 0])), y[1]) < 1e-9
    mapper.optimize()
    for T in mapper.chunk_poses().values():
        R = R0.T @ (T[:3, :3] / np.linalg.norm(T[:3, 0]))
        assert np.abs(R[1, [0, 2]]).max() < 1e-12


def test_perturbed_chunks_stay_close_in_both_modes(scene):
    gt = scene.gt_map_trajectory()
    for mode in ("ga", "sim3"):
        mapper, reports = _run(scene.chunks(PERTURB, seed=1), mode=mode, fix_scale="false")
        assert all(r.accepted for r in reports) and mapper.group == ("simy3" if mode == "ga" else "sim3")
        ev = evaluate_trajectories(mapper.trajectory(), gt, align="simy3")
        assert ev["APE_t"] < 0.15, (mode, ev["APE_t"])


# ---------------------------------------------------------------- section 8: bad input

def test_duplicate_and_invalid_chunks_are_reported_not_raised(scene):
    chunks = scene.chunks()
    mapper, _ = _run(chunks[:2])
    dup = mapper.add_chunk(chunks[1])
    assert dup.duplicate and not dup.accepted
    bad = scene.chunks()[2]
    bad.conf = bad.conf[:, :5]
    report = mapper.add_chunk(bad)
    assert not report.accepted and "invalid" in report.rejected[0][1]
    st = mapper.stats
    assert (st["chunks"], st["duplicates"], st["invalid"]) == (2, 1, 1)


def test_chunk_sharing_no_frames_starts_a_new_segment(scene):
    chunks = scene.chunks()
    mapper, reports = _run([chunks[0], chunks[2]])
    assert reports[1].accepted and reports[1].new_segment and reports[1].edges == []
    assert mapper.stats["segments"] == 2
    # placed so that its first camera sits where the newest chunk's last camera is
    traj = mapper.trajectory()
    first_new = traj.T_world_cam[traj.stamps_ns == chunks[2].stamps[0]][0]
    last_old = traj.T_world_cam[traj.stamps_ns == chunks[0].stamps[-1]][0]
    assert np.allclose(first_new[:3, 3], last_old[:3, 3], atol=1e-6)
    # the chunk in between joins the two segments
    report = mapper.add_chunk(chunks[1])
    assert sorted(report.edges) == [(0, "sequential"), (2, "sequential")] and mapper.stats["segments"] == 1
    assert len(mapper.trajectory()) == len(np.unique(np.concatenate([c.stamps for c in chunks[:3]])))


def test_out_of_order_chunks_give_the_same_map(scene):
    chunks = scene.chunks()
    ordered, _ = _run(chunks)
    shuffled, reports = _run([chunks[i] for i in (0, 1, 3, 2, 5, 4)])
    assert all(r.accepted for r in reports)
    shuffled.optimize()
    # another order is other arithmetic (edges and iSAM2 steps in another order): 7e-6 measured
    assert np.allclose(shuffled.trajectory().T_world_cam, ordered.trajectory().T_world_cam, atol=5e-5)


def test_rejected_alignment_is_logged_with_reason(scene):
    chunks = scene.chunks()
    broken = scene.chunks()[1]
    rng = np.random.default_rng(0)
    broken.points[:7] = rng.uniform(-5, 5, broken.points[:7].shape).astype(np.float32)  # garbage overlap
    mapper, reports = _run([chunks[0], broken])
    assert reports[1].rejected and reports[1].rejected[0][0] == 0 and reports[1].new_segment
    assert mapper.stats["alignments_rejected"] == 1


def test_loop_after_reset_is_rejected_not_raised(scene):
    mapper, _ = _run(scene.chunks()[:3])
    loop = scene.loop_chunk(100, np.arange(0, 3), np.arange(40, 43))
    mapper.reset()
    report = mapper.add_chunk(loop)
    assert not report.accepted and mapper.stats["loops_rejected"] == 1 and mapper.stats["chunks"] == 0
    assert len(mapper.trajectory()) == 0 and len(mapper.map_cloud()[0]) == 0


# ---------------------------------------------------------------- loops

@pytest.fixture(scope="module")
def loop_scene():
    return Scene(169, seed=2)  # 9 chunks, one lap: the last frames revisit the first


def test_loop_closure_halves_the_error_and_a_false_loop_does_not_wreck_it(loop_scene):
    gt = loop_scene.gt_map_trajectory()
    chunks = loop_scene.chunks(PERTURB, seed=4)
    n = len(loop_scene.stamps)
    start, end = np.arange(0, 3), np.arange(n - 3, n)
    true_loop = loop_scene.loop_chunk(100, start, end, noise=0.002)
    wrong = np.eye(4)
    wrong[:3, 3] = [1.0, 0.0, 1.5]
    false_loop = loop_scene.loop_chunk(101, np.arange(30, 33), np.arange(100, 103), wrong_T=wrong)

    def ape(loops):
        # Cauchy at 3 sigma: at the default 1 sigma the true loop is down-weighted too (APE_t 0.100 -> 0.090 only)
        mapper, reports = _run(chunks + loops, fix_scale="false", loop_kernel_param=3.0)
        for r in reports[len(chunks):]:
            assert r.accepted and r.optimized == "batch" and len(r.edges) >= 2
        return evaluate_trajectories(mapper.trajectory(), gt, align="simy3")["APE_t"], mapper

    no_loops, _ = ape([])
    with_loop, mapper = ape([true_loop])
    with_both, mapper_false = ape([true_loop, false_loop])
    assert with_loop <= 0.55 * no_loops, (with_loop, no_loops)  # 0.44 measured
    assert with_both <= 1.1 * with_loop, (with_both, with_loop)
    assert mapper.stats["loops_accepted"] == 1 and mapper_false.stats["loop_edges"] >= 4


# ---------------------------------------------------------------- map and persistence

def test_map_assembly_bounds_points_by_the_voxel_grid():
    assembly = MapAssembly(voxel_size=0.1)
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, (5000, 3)).astype(np.float32)  # a 1 m cube: at most 1000 voxels
    poses = {}
    for cid in range(20):  # the same place seen 20 times
        assembly.add(cid, pts, np.zeros((5000, 3), np.uint8))
        poses[cid] = np.eye(4)
        xyz, _ = assembly.merge(poses)
        assert len(xyz) <= 1000 and assembly.num_points() <= 1000
    keys = np.floor(xyz / 0.1).astype(int)
    assert len(np.unique(keys, axis=0)) == len(xyz)
    packed = pack_xyzrgb(xyz, np.full((len(xyz), 3), [1, 2, 3], np.uint8))
    assert packed.dtype.itemsize == 16 and packed["rgb"][:1].view(np.uint32)[0] == (1 << 16) | (2 << 8) | 3


def test_save_load_gives_the_same_poses_and_continues(scene, tmp_path):
    chunks = scene.chunks(PERTURB, seed=2)
    full, _ = _run(chunks, fix_scale="false")
    half, _ = _run(chunks[:3], fix_scale="false")
    half.save(tmp_path / "state")
    half.save(tmp_path / "state")  # overwriting is atomic too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state"]
    loaded = Mapper.load(tmp_path / "state")
    for cid, T in half.chunk_poses().items():  # re-solved on load: the last bits follow the CPU's float path
        np.testing.assert_allclose(loaded.chunk_poses()[cid], T, rtol=1e-12, atol=1e-12)
    (xyz_loaded, rgb_loaded), (xyz_half, rgb_half) = loaded.map_cloud(), half.map_cloud()
    np.testing.assert_allclose(xyz_loaded, xyz_half, rtol=1e-6, atol=1e-6)  # float32 points of those poses
    np.testing.assert_array_equal(rgb_loaded, rgb_half)
    assert loaded.stats == half.stats
    for c in chunks[3:]:
        assert loaded.add_chunk(c).accepted
    assert np.allclose(loaded.trajectory().T_world_cam, full.trajectory().T_world_cam, atol=1e-4)


def test_export_writes_ply_tum_and_chunk_json(scene, tmp_path):
    mapper, _ = _run(scene.chunks())
    paths = mapper.export(tmp_path)
    xyz, rgb = read_ply(paths["map"])
    assert np.allclose(xyz, mapper.map_cloud()[0]) and rgb.shape == xyz.shape
    traj = read_tum_trajectory(paths["trajectory"])
    assert np.array_equal(traj.stamps_ns, scene.stamps)
    assert np.allclose(traj.T_world_cam, mapper.trajectory().T_world_cam, atol=1e-6)
    info = json.loads(paths["chunks"].read_text())
    assert [c["chunk_id"] for c in info["chunks"]] == list(range(6)) and info["stats"]["edges"] == 5


def test_config_round_trip_and_unknown_keys():
    cfg = MapperConfig(mode="ga", voxel_size=0.05)
    assert MapperConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="bogus"):
        MapperConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError):
        MapperConfig(mode="se3")
    with pytest.raises(ValueError):
        MapperConfig(loop_kernel="l2")
    assert [MapperConfig(fix_scale=v).fixed_scale for v in ("auto", "true", "false")] == [None, True, False]
    with pytest.raises(ValueError) as err:  # every bad value in one error
        MapperConfig(fix_scale="yes", voxel_size=0, align_min_points=2.5)
    assert all(f"{name}=" in str(err.value) for name in ("fix_scale", "voxel_size", "align_min_points"))
    saved_before = dict(cfg.to_dict(), fix_scale=False)  # a state saved when fix_scale was a bool
    assert MapperConfig.from_dict(saved_before).fix_scale == "false"


def test_insert_skips_occupied_voxels():
    assembly = MapAssembly(voxel_size=0.5)
    grid = np.stack(np.meshgrid(*[np.arange(4) * 0.5 + 0.25] * 3, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    rgb = np.zeros((len(grid), 3), np.uint8)
    poses = {0: np.eye(4)}
    assert assembly.insert(0, grid, rgb, poses) == 64
    shifted = np.eye(4)
    shifted[0, 3] = 1.0  # half of chunk 1's voxels are chunk 0's
    poses[1] = shifted
    assert assembly.insert(1, grid, rgb, poses) == 32 and assembly.num_points() == 96
    xyz = assembly.packed(poses)
    assert len(np.unique(np.floor(np.stack([xyz["x"], xyz["y"], xyz["z"]], 1) / 0.5), axis=0)) == 96


def _as_camera_chunk(pred):
    """The same prediction in its first camera's optical frame (a VGGT-style chunk)."""
    T_cam0_chunk = np.linalg.inv(pred.T_chunk_cam[0])
    pred.points = (pred.points @ T_cam0_chunk[:3, :3].T + T_cam0_chunk[:3, 3]).astype(np.float32)
    pred.T_chunk_cam = T_cam0_chunk @ pred.T_chunk_cam
    pred.frame = "camera"
    return pred


def test_camera_chunks_use_sim3_and_the_first_cameras_gravity_for_the_map_frame(scene):
    chunks = [_as_camera_chunk(c) for c in scene.chunks()]
    mapper, reports = _run(chunks)
    assert mapper.group == "sim3" and mapper.stats["fix_scale"] is True  # exact chunks are metric
    assert all(r.accepted for r in reports)
    assert np.allclose(mapper.trajectory().T_world_cam, scene.gt_map_trajectory().T_world_cam, atol=1e-5)
    gravity_chunk = scene.chunks()[0]
    gravity_chunk.chunk_id = 99
    report = mapper.add_chunk(gravity_chunk)
    assert not report.accepted and "frame" in report.rejected[0][1] and mapper.stats["frame_mismatch"] == 1


def test_empty_mapper_saves_and_loads(tmp_path):
    Mapper().save(tmp_path / "empty")
    loaded = Mapper.load(tmp_path / "empty")
    assert loaded.stats["chunks"] == 0 and len(loaded.trajectory()) == 0 and loaded.chunk_poses() == {}
    from g3t_ros.mapping.persistence import MapperStateError
    with pytest.raises(MapperStateError):
        Mapper.load(tmp_path / "missing")


def _snapshot(mapper: Mapper) -> dict:
    traj = mapper.trajectory()
    xyz, rgb = mapper.map_cloud()
    stats = {k: v for k, v in mapper.stats.items() if k not in ("chunks_seen", "solve_failures")}
    return {"stamps": traj.stamps_ns, "T": traj.T_world_cam, "xyz": xyz, "rgb": rgb, "stats": stats,
            "anchors": sorted(mapper.graph.anchors), "edges": [(e.i, e.j, e.kind) for e in mapper.graph.edges],
            "store": sorted(mapper.store.chunks)}


def _assert_same(a: dict, b: dict) -> None:
    assert a["stats"] == b["stats"] and a["anchors"] == b["anchors"] and a["edges"] == b["edges"]
    assert a["store"] == b["store"]
    np.testing.assert_array_equal(a["stamps"], b["stamps"])
    np.testing.assert_allclose(a["T"], b["T"], atol=1e-9)  # the same estimate, re-solved by a fresh iSAM2
    np.testing.assert_allclose(a["xyz"], b["xyz"], atol=1e-5)
    np.testing.assert_array_equal(a["rgb"], b["rgb"])


@pytest.mark.parametrize("failing", ["batch", "isam2-then-batch"])
def test_a_failed_solve_leaves_the_mapper_as_it_was_and_reports_the_chunk(loop_scene, monkeypatch, failing):
    """A loop chunk whose batch solve fails (or an iSAM2 update failing, then its batch fallback):
    not accepted, the reason reported and counted, the mapper exactly as before the chunk, and it
    maps the next chunks as if the failed one had never come."""
    from g3t_ros.mapping.pose_graph import PoseGraph

    chunks = loop_scene.chunks(PERTURB, seed=4)
    n = len(loop_scene.stamps)
    loop = loop_scene.loop_chunk(100, np.arange(0, 3), np.arange(n - 3, n), noise=0.002)
    # the loop chunk goes to the batch solve; the last sequential chunk to iSAM2, then its batch fallback
    base, rest = (chunks, [loop]) if failing == "batch" else (chunks[:-1], [chunks[-1], loop])
    mapper, _ = _run(base, fix_scale="false")
    before = _snapshot(mapper)
    bad = rest[0]

    def broken(solve):
        def solve_unless_the_bad_chunk_is_in(graph):  # the graph without it solves as before
            if bad.chunk_id in graph:
                raise RuntimeError("Indeterminant linear system detected (injected)")
            return solve(graph)
        return solve_unless_the_bad_chunk_is_in

    for solve in ("optimize",) if failing == "batch" else ("update", "optimize"):
        monkeypatch.setattr(PoseGraph, solve, broken(getattr(PoseGraph, solve)))
    report = mapper.add_chunk(bad)
    assert not report.accepted and report.edges == [] and not report.new_segment
    assert report.rejected[-1][0] == -1 and "solve failed" in report.rejected[-1][1]
    assert mapper.stats["solve_failures"] == 1
    monkeypatch.undo()
    _assert_same(_snapshot(mapper), before)

    # the failed chunk never happened: the rest maps exactly as in a mapper that never saw it
    reference, _ = _run(base, fix_scale="false")
    for mapped in (mapper, reference):
        assert all(mapped.add_chunk(c).accepted for c in rest)
    _assert_same(_snapshot(mapper), _snapshot(reference))


def test_a_failed_first_solve_leaves_an_empty_mapper(scene, monkeypatch):
    from g3t_ros.mapping.pose_graph import PoseGraph

    mapper = Mapper(MapperConfig(**CFG))
    monkeypatch.setattr(PoseGraph, "update", lambda graph: (_ for _ in ()).throw(RuntimeError("injected")))
    monkeypatch.setattr(PoseGraph, "optimize", lambda graph: (_ for _ in ()).throw(RuntimeError("injected")))
    report = mapper.add_chunk(scene.chunks()[0])
    assert not report.accepted and mapper.graph is None and not mapper.store.chunks
    monkeypatch.undo()
    assert mapper.add_chunk(scene.chunks()[0]).accepted and mapper.stats["chunks"] == 1
