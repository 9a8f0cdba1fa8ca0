"""The twins cannot drift: every definition the two scripts share by name (functions, methods, tables) reads the
same in both once the learner's and the buffer's names are mapped (drq -> sac, EnsembleDrQ -> EnsembleSAC,
FrameStackReplayBuffer -> ReplayBuffer) and docstrings, strings and annotations are set aside; the exceptions are
the allow-list below, each with its reason. Change a shared definition in one script and this fails until the other
follows or the allow-list says why not."""

import ast
import os

from conftest import ROOT

RENAMED = {"drq": "sac", "EnsembleDrQ": "EnsembleSAC", "FrameStackReplayBuffer": "ReplayBuffer"}

INTENDED = {
    # pixels: the actors and critics sit on the conv encoder's features (an embedding each, DrQ's heads)
    "Actor.__init__",
    "Actor.forward",
    "Actor.sample",
    "Actor.deterministic_action",
    "Actor.weight_matrices",
    "EnsembleCritic.__init__",
    "EnsembleCritic.forward",
    # pixels: every policy, rollout and distillation step encodes the frames first (`encode`)
    "actor_policy",
    "evaluate",
    "play_episodes",
    "distill",
    "run_generation",
    "q_bias",
    # the environment: gymnasium MuJoCo from state against DMC from pixels (action repeat, frame stack, GL)
    "make_env",
    "start_run",
    "random_states",
    "set_random_states",
    "evaluate_checkpoint",
    "load_checkpoint",
    "model_state",
    "main",
    # what is saved: the frame ring's filled frames beside the transitions
    "FILLED_ROWS",
    # the machinery around the pixel loop: action repeat, buffer bytes, the Q-bias env's longer episodes
    "RunMachinery.__init__",
    "RunMachinery.evaluate_and_report",
    "RunMachinery.finish",
    "RunMachinery.generation_boundary",
    "RunMachinery.models",
    "RunMachinery.save",
    # each script's own flags' ranges (test_the_twins_share_their_numeric_ranges compares the shared ones)
    "NUMERIC_RANGES",
    # what a run needs in memory: MuJoCo state vectors and small envs against frames, a conv trunk and DMC renderers
    "ENV_BYTES",
    "memory_needed",
}


class Normalised(ast.NodeTransformer):
    def visit_Name(self, node):
        node.id = RENAMED.get(node.id, node.id)
        return node

    def visit_arg(self, node):
        node.arg, node.annotation = RENAMED.get(node.arg, node.arg), None
        return node

    def visit_Attribute(self, node):
        self.generic_visit(node)
        node.attr = RENAMED.get(node.attr, node.attr)
        return node

    def visit_Constant(self, node):
        if isinstance(node.value, str):
            node.value = "<str>"
        return node

    def visit_FunctionDef(self, node):
        if node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant):
            node.body = node.body[1:] or [ast.Pass()]  # the docstring
        node.returns = None
        self.generic_visit(node)
        return node


def shared_definitions(script):
    """{name: normalised AST dump} of a script's top-level functions, classes' methods and NAME = ... tables."""
    with open(os.path.join(ROOT, script)) as f:
        tree = ast.parse(f.read())
    out = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            for sub in node.body:
                if isinstance(sub, ast.FunctionDef):
                    out[f"{node.name}.{sub.name}"] = ast.dump(Normalised().visit(sub))
        elif isinstance(node, ast.FunctionDef):
            out[node.name] = ast.dump(Normalised().visit(node))
        elif isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            out[node.targets[0].id] = ast.dump(Normalised().visit(node))
    return out


def test_every_shared_definition_reads_the_same_in_both_scripts_but_the_intended_differences():
    state, pixels = shared_definitions("erltd_continuous.py"), shared_definitions("erltd_drq_pixels.py")
    shared = set(state) & set(pixels)
    drifted = sorted(name for name in shared - INTENDED if state[name] != pixels[name])
    assert not drifted, f"changed in one twin only (make the other follow, or add to INTENDED with why): {drifted}"
    assert INTENDED <= shared, f"INTENDED names no longer shared: {sorted(INTENDED - shared)}"
    assert len(shared - INTENDED) >= 50  # most of what they share is the same code
