"""The twins cannot drift: every definition the two scripts share by name (functions, methods of the classes they
share, dataclass fields, tables) reads the same in both once the learner's and the buffer's names are mapped
(drq -> sac, EnsembleDrQ -> EnsembleSAC, FrameStackReplayBuffer -> ReplayBuffer, DrQ -> SAC in strings) and
docstrings and annotations of arguments are set aside; strings (messages, keys) are compared. The exceptions are
the allow-lists below, each name with its reason. Change a shared definition in one script and this fails until the
other follows or an allow-list says why not."""

import ast
import os

from conftest import ROOT

RENAMED = {"drq": "sac", "EnsembleDrQ": "EnsembleSAC", "FrameStackReplayBuffer": "ReplayBuffer"}
RENAMED_WORDS = {"DrQ": "SAC"}  # in strings: "--pop-size 0 for plain DrQ" is the state script's "plain SAC"

ENCODED = "pixels: every policy, rollout and distillation step encodes the frames first (`encode`)"
ENCODER = "pixels: the actors and critics sit on the conv encoder's features (an embedding each, DrQ's heads)"
DRQ_UPDATE = "pixels: DrQ's update (random shifts of s and s', the target averaged over shifts, the encoder trained)"
FRAME_RING = "pixels: the buffer keeps each frame once and rebuilds the stacks (frame indices, episode starts)"
DMC = "the environment: gymnasium MuJoCo from state against DMC from pixels (action repeat, frame stack, GL)"
MEMORY = "what a run needs in memory: state vectors and small envs against frames, a conv trunk and DMC renderers"
INTENDED = {
    "Actor.__init__": ENCODER,
    "Actor.forward": ENCODER,
    "Actor.sample": "state: --tanh-correction epsilon (the authors' bounded log-prob); pixels: DrQ's exact one only",
    "Actor.deterministic_action": ENCODER,
    "Actor.weight_matrices": "pixels: the mutated matrices include each member's embedding",
    "EnsembleCritic.__init__": ENCODER,
    "EnsembleCritic.forward": ENCODER,
    "new_actor": ENCODER,
    "new_critic": ENCODER,
    "EnsembleSAC.__init__": ENCODER,
    "EnsembleSAC.target_values": DRQ_UPDATE,
    "EnsembleSAC.critic_loss": DRQ_UPDATE,
    "EnsembleSAC.critic_step": DRQ_UPDATE,
    "EnsembleSAC.actor_loss": "pixels: detached conv features, --actor-q auto (DrQ's min); state: update()'s noise",
    "EnsembleSAC.actor_and_alpha_step": "state: the noise is drawn in update() (--noise-per); pixels: in actor_loss",
    "EnsembleSAC.update": "state: update_schedule's SAC-parity flags; pixels: DrQ's schedule, the whole critic's target",
    "ReplayBuffer.__init__": FRAME_RING,
    "ReplayBuffer.add": FRAME_RING,
    "ReplayBuffer.sample": FRAME_RING,
    "actor_policy": ENCODED,
    "evaluate": ENCODED,
    "play_episodes": ENCODED,
    "distill": ENCODED,
    "run_generation": ENCODED,
    "q_bias": ENCODED,
    "make_env": DMC,
    "start_run": "pixels: the env id is parsed before the run folder exists, and cuDNN picks its conv kernels",
    "random_states": "the envs' random states: gymnasium's np_random and action space against each DMC task's",
    "set_random_states": "the envs' random states: gymnasium's np_random and action space against each DMC task's",
    "evaluate_checkpoint": "pixels: the saved run's env and image size, and the encoder, are rebuilt from its flags",
    "load_checkpoint": ENCODER,
    "model_state": "pixels: the observation's shape (frames x stack) where the state script saves its length",
    "main": "pixels: action repeat, the learning start in agent steps, the frame ring's writers",
    "FILLED_ROWS": "what is saved: the frame ring's filled frames beside the transitions",
    "RunMachinery.__init__": "pixels: action repeat, buffer bytes, the learning start in agent steps",
    "RunMachinery.finish": "pixels: the summary names the action repeat and the buffer's bytes",
    "Evaluations.__init__": "pixels: action repeat, the Q-bias env's longer episodes",
    "Evaluations.run_due": ENCODED,
    "ENV_BYTES": MEMORY,
    "memory_needed": MEMORY,
    "Generation.frames": "state: a generation's frames; pixels counts agent steps (frames = steps x action repeat)",
    "Generation.steps": "state: a generation's frames; pixels counts agent steps (frames = steps x action repeat)",
}
# Args: the flags' names and types are compared, not their defaults (the authors' MuJoCo settings against DrQ's)
SAC_PARITY = "state: CleanRL's SAC choices and the authors' code's where they differ (benchmark/run.py sac-cleanrl)"
PIXELS = "pixels: DMC from pixels (action repeat, frames, encoder, augmentation, DrQ's initialisation)"
INTENDED_FLAGS = {
    "Args.compile": "state: torch.compile of the update (benchmark/compile_cost.py); pixels: not measured yet",
    "Args.actor_q": "pixels: auto, DrQ's min where the backup is min",
    "Args.learning_starts": "pixels: -1 is auto (DrQ's 1,000 agent steps), so its Range starts at -1",
    **{f"Args.{name}": SAC_PARITY for name in ("actor_log_std", "critic_activation", "critic_norm", "next_action_actor")},
    **{f"Args.{name}": SAC_PARITY for name in ("noise_per", "policy_delay_compensation", "tanh_correction")},
    **{f"Args.{name}": SAC_PARITY for name in ("target_frequency", "episode_actor_steps")},
    **{
        f"Args.{name}": PIXELS
        for name in ("action_repeat", "encoder_chunk", "fast_render", "feature_dim", "frame_stack", "image_size")
    },
    **{f"Args.{name}": PIXELS for name in ("init", "num_augmentations")},
}
SHARED_CLASSES = ("Args", "LoopState", "Generation", "Run", "Mutation", "EnsembleSAC", "ReplayBuffer", "RunMachinery")
SHARED_CLASSES += ("Checkpoints", "Guard", "Logs", "Evaluations", "Range")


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
            for word, renamed in RENAMED_WORDS.items():
                node.value = node.value.replace(word, renamed)
        return node

    def visit_FunctionDef(self, node):
        if node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant):
            node.body = node.body[1:] or [ast.Pass()]  # the docstring
        node.returns = None
        self.generic_visit(node)
        return node


def shared_definitions(script):
    """{name: normalised AST dump} of a script's top-level functions, NAME = ... tables, and its classes' methods and
    fields under the mapped class name (EnsembleDrQ.update is EnsembleSAC.update); Args' fields without defaults."""
    with open(os.path.join(ROOT, script)) as f:
        tree = ast.parse(f.read())
    out = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            name = RENAMED.get(node.name, node.name)
            for sub in node.body:
                if isinstance(sub, ast.FunctionDef):
                    out[f"{name}.{sub.name}"] = ast.dump(Normalised().visit(sub))
                elif isinstance(sub, ast.AnnAssign) and isinstance(sub.target, ast.Name):
                    if name == "Args":
                        sub.value = None  # each script's defaults
                    out[f"{name}.{sub.target.id}"] = ast.dump(Normalised().visit(sub))
        elif isinstance(node, ast.FunctionDef):
            out[node.name] = ast.dump(Normalised().visit(node))
        elif isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            out[node.targets[0].id] = ast.dump(Normalised().visit(node))
    return out


STATE, PIXELS_DEFS = shared_definitions("erltd_continuous.py"), shared_definitions("erltd_drq_pixels.py")


def test_every_shared_definition_reads_the_same_in_both_scripts_but_the_intended_differences():
    shared = set(STATE) & set(PIXELS_DEFS)
    allowed = INTENDED.keys() | INTENDED_FLAGS.keys()
    drifted = sorted(name for name in shared - allowed if STATE[name] != PIXELS_DEFS[name])
    assert not drifted, f"changed in one twin only (make the other follow, or add to INTENDED with why): {drifted}"
    stale = sorted(name for name in allowed & shared if STATE[name] == PIXELS_DEFS[name])
    assert not stale, f"allowed to differ but the same again (take them off the allow-list): {stale}"
    assert len(shared - allowed) >= 150  # most of what they share is the same code and the same flags


def test_the_shared_classes_have_the_same_fields_and_methods_but_the_intended_ones():
    """A field or method of a class both scripts have is in both (Generation.frames against .steps is said), except
    the pixel script's own helpers of the frame ring and the encoder, listed here."""
    own_helpers = {"EnsembleSAC.encode", "ReplayBuffer._store_frame", "ReplayBuffer.sample_obs", "ReplayBuffer.stacked"}
    for cls in SHARED_CLASSES:
        state = {name for name in STATE if name.startswith(f"{cls}.")}
        pixels = {name for name in PIXELS_DEFS if name.startswith(f"{cls}.")}
        one_sided = sorted((state ^ pixels) - INTENDED.keys() - INTENDED_FLAGS.keys() - own_helpers)
        assert not one_sided, f"{cls}: in one twin only (add it to the other, or to an allow-list with why): {one_sided}"


def test_every_allowance_names_something_and_gives_its_reason():
    for name, reason in {**INTENDED, **INTENDED_FLAGS}.items():
        assert name in STATE or name in PIXELS_DEFS, f"{name} is in neither script"
        assert len(reason.split()) >= 5, f"{name}: say why in a line"
