"""benchmark/gpu_check.py on this CPU machine: its dry run (the wheel list, the commands, the correctness step CPU
against CPU), and that its checks fail when what they check is wrong."""

import json
import os
import sys

import torch

from conftest import ROOT

sys.path.insert(0, os.path.join(ROOT, "benchmark"))
import gpu_check  # noqa: E402


def test_the_dry_run_lists_every_wheel_parses_every_command_and_agrees_with_itself(tmp_path):
    assert gpu_check.main(["--dry-run", "--out", str(tmp_path)]) == 0
    report = json.load(open(tmp_path / "gpu_check_dry-run.json"))
    assert report["missing_wheels"] == {"state": [], "pixels": []}
    assert report["commands_parsed"] == 4 + len(gpu_check.speed_rows()) + len(gpu_check.pixel_rows())
    for key in ("correctness", "correctness_pixels"):
        assert report[key]["passed"] and report[key]["max_weight_abs_diff"] == 0.0
    # the pixel learner's batch of 64 reaches the conv trunk as pieces of --encoder-chunk 32 on a CPU (issue 53)
    assert report["correctness_pixels"]["encoder_batches"] == {"cpu": [32], "device": [32]}
    assert "passed" in open(tmp_path / "gpu_check_dry-run.md").read()


def test_a_package_the_gpu_runs_need_and_the_list_lacks_is_found(monkeypatch):
    monkeypatch.setitem(gpu_check.WHEELS, "pixels", [w for w in gpu_check.WHEELS["pixels"] if "dm-tree" not in w])
    monkeypatch.setitem(gpu_check.WHEELS, "state", [w for w in gpu_check.WHEELS["state"] if "typeguard" not in w])
    assert gpu_check.missing_wheels("pixels") == ["dm-tree"]
    assert gpu_check.missing_wheels("state") == ["typeguard"]


def test_learners_that_disagree_fail_the_correctness_step(monkeypatch):
    built = []

    def perturbed(device):
        sac, modules = real(device)
        if built:  # the second device's learner: one weight off by ten tolerances
            with torch.no_grad():
                sac.critic.hidden[0].weight.view(-1)[0] += 10 * gpu_check.TOLERANCE["atol"] + 1e-3
        built.append(device)
        return sac, modules

    real = gpu_check.state_learner
    monkeypatch.setattr(gpu_check, "state_learner", perturbed)
    result = gpu_check.compare_update("state", "cpu")
    assert not result["passed"] and result["worst_over_tolerance"] > 1


def test_random_draws_inside_the_context_are_the_cpu_generators_whatever_the_device_asked():
    torch.manual_seed(3)
    plain = [torch.randn(4), torch.randint(0, 9, (5,)), torch.randperm(6), torch.randn_like(torch.zeros(2))]
    torch.manual_seed(3)
    with gpu_check.RandomOnCPU():
        drawn = [
            torch.randn(4, device="cpu"),
            torch.randint(0, 9, (5,), device="cpu"),
            torch.randperm(6),
            torch.randn_like(torch.zeros(2)),
        ]
    assert all(torch.equal(a, b) for a, b in zip(plain, drawn))


def test_a_wheel_slimmed_of_a_folder_keeps_the_rest_and_its_record(tmp_path):
    import zipfile

    path = tmp_path / "pkg-1.0-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("pkg/__init__.py", "x = 1\n")
        z.writestr("pkg/big/asset.bin", b"0" * 1000)
        z.writestr("pkg-1.0.dist-info/RECORD", "pkg/__init__.py,,\npkg/big/asset.bin,,\n")
    gpu_check.slim_wheel(str(path), ("pkg/big/",))
    with zipfile.ZipFile(path) as z:
        assert z.namelist() == ["pkg/__init__.py", "pkg-1.0.dist-info/RECORD"]
        assert z.read("pkg-1.0.dist-info/RECORD") == b"pkg/__init__.py,,\n"
