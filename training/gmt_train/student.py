"""`gmt-train student`: DAgger distillation. The student acts in the environment; the teacher labels
every visited state with its action mean; the student minimises the L2 distance to those labels."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

from gmt_train.run_config import RunConfig
from gmt_train.teacher import device, model_config, save, split_data, update_threads

if TYPE_CHECKING:
    import torch

    from gmt_train.networks import ModelConfig, Student
    from gmt_train.ppo import ActorCritic


def load_teacher(path: Path) -> tuple[ActorCritic, ModelConfig, dict]:
    """The teacher, its model config, and where its run stood (iteration, samples)."""
    import torch

    return teacher_from_state(torch.load(path, map_location=device(), weights_only=False))


def teacher_from_state(state: dict) -> tuple[ActorCritic, ModelConfig, dict]:
    """load_teacher on a checkpoint already read."""
    from gmt_train.networks import ModelConfig
    from gmt_train.ppo import ActorCritic

    meta = {"iteration": int(state.get("iteration", 0)), "samples": int(state.get("samples", 0))}
    mcfg = ModelConfig.from_dict(state["model_config"])
    model = ActorCritic(mcfg, mcfg).to(device())
    model.load_state_dict(state["model"])
    model.eval()
    return model, mcfg, meta


def record_teacher(student_dir: Path, teacher_ckpt: Path, meta: dict, student_samples: int, fresh: bool) -> list[dict]:
    """student/teachers.json: which teacher checkpoint labelled the student from which of its samples
    on (a resumed student may switch to a newer teacher), so the model card counts the right teacher."""
    path = student_dir / "teachers.json"
    rows = [] if fresh or not path.exists() else json.loads(path.read_text())
    entry = {"from_student_samples": student_samples, "checkpoint": str(teacher_ckpt),
             "teacher_iteration": meta["iteration"], "teacher_samples": meta["samples"]}  # fmt: skip
    if not rows or rows[-1]["teacher_samples"] != entry["teacher_samples"]:
        rows.append(entry)
        student_dir.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rows, indent=2) + "\n")
    return rows


def train_student(cfg: RunConfig, teacher_ckpt: Path, resume: bool = True, max_iterations: int | None = None,
                  quiet: bool = False) -> dict:  # fmt: skip
    import torch

    from gmt_train.env.tracking_env import TrackingEnv
    from gmt_train.networks import Student
    from gmt_train.run_log import RunLog

    torch.manual_seed(cfg.seed)
    run = cfg.run_dir
    run.mkdir(parents=True, exist_ok=True)
    (run / "student_config.json").write_text(json.dumps(cfg.to_dict(), indent=2, default=str))
    teacher, _, teacher_meta = load_teacher(teacher_ckpt)
    train, held = split_data(cfg)
    env = TrackingEnv(train, cfg.env)
    obs = env.get_observations()
    scfg = model_config(cfg, "student", env.obs_sizes["student"], env)
    student = Student(scfg).to(device())
    opt = torch.optim.Adam(student.parameters(), lr=cfg.student_lr)
    ckpt = run / "student_last.pt"
    it, samples = 0, 0
    if resume and ckpt.exists():
        state = torch.load(ckpt, map_location=device(), weights_only=False)
        student.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        for g in opt.param_groups:  # the config's step size applies on resume (load_state_dict restores the old one)
            g["lr"] = cfg.student_lr
        it, samples = state["iteration"], state["samples"]
    record_teacher(run / "student", teacher_ckpt, teacher_meta, samples, fresh=samples == 0)
    log = RunLog(run / "student", cfg.student_samples, samples)
    T, n = cfg.ppo.steps_per_env, env.num_envs
    losses: list[float] = []
    chooser = update_threads(cfg)
    while samples < cfg.student_samples and (max_iterations is None or it < max_iterations):
        t_iter = time.time()
        s_obs, labels = [], []
        falls = 0.0
        for _ in range(T):
            with torch.no_grad():
                label = teacher.mean(obs["teacher"])
                student.norm.update(obs["student"])
                act = student(obs["student"])[0]
            s_obs.append(obs["student"])
            labels.append(label)
            obs, _, _, extras = env.step(act)  # the student drives: DAgger visits the student's states
            falls += extras["log"]["/episode/fall_rate"] / T
        x, y = torch.cat(s_obs), torch.cat(labels)
        t_collect = time.time() - t_iter
        t_up = time.time()
        with chooser.threads() as threads:
            epoch_loss = _fit(student, opt, x, y, cfg.student_epochs)
        t_update = time.time() - t_up
        it += 1
        samples += T * n
        losses.append(epoch_loss / (cfg.student_epochs * 4))
        row = {"loss/imitation": losses[-1], "episode/fall_rate": falls, "time/iteration_s": time.time() - t_iter,
               "time/collect_s": t_collect, "time/update_s": t_update, "time/update_threads": threads,
               "time/update_share": t_update / (time.time() - t_iter)}  # fmt: skip
        if held and cfg.eval_every and it % cfg.eval_every == 0:
            from gmt_train.env_eval import evaluate

            last = evaluate(lambda o: student(o)[0], held, cfg.env, "student", cfg.eval_seconds)
            row.update({f"eval/{k}": v for k, v in last["aggregate"].items()})
        log.write(samples, row)
        if not quiet:
            log.progress(samples, f"it {it} | imitation loss {losses[-1]:.4f} | falls/step {falls:.4f}")
        if it % cfg.checkpoint_every == 0:
            save(ckpt, model=student.state_dict(), optimizer=opt.state_dict(), iteration=it, samples=samples,
                 model_config=scfg.to_dict(), run_config=cfg.to_dict())  # fmt: skip
    save(ckpt, model=student.state_dict(), optimizer=opt.state_dict(), iteration=it, samples=samples,
         model_config=scfg.to_dict(), run_config=cfg.to_dict())  # fmt: skip
    log.close()
    return {"iterations": it, "samples": samples, "losses": losses, "held_out": [m.name for m in held]}


def _fit(student: Student, opt, x: torch.Tensor, y: torch.Tensor, epochs: int) -> float:
    """L2 regression of the student's action means onto the teacher's labels; summed minibatch loss."""
    import torch

    total = 0.0
    with torch.no_grad():  # the normaliser does not move during the fit: normalise once (bit-for-bit the same)
        normed = student.norm(x)
    for _ in range(epochs):
        perm = torch.randperm(x.shape[0])
        for chunk in perm.split(max(1, x.shape[0] // 4)):
            loss = ((student(x[chunk], normed[chunk])[0] - y[chunk]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(student.parameters(), 1.0)
            opt.step()
            total += loss.item()
    return total


def register(sub) -> None:
    s = sub.add_parser("student", help="DAgger student distilled from a teacher checkpoint")
    s.add_argument("--teacher", required=True, help="teacher checkpoint (runs/<name>/teacher_last.pt)")
    s.add_argument("--config", default=None)
    s.add_argument("--fresh", action="store_true")
    s.add_argument("--iterations", type=int, default=None)
    s.add_argument("--no-moe", action="store_true", help="an MLP student of matching parameter count")
    s.set_defaults(func=_student)


def _student(args) -> int:
    from gmt_train.teacher import load_command_config

    cfg = load_command_config(args)
    result = train_student(cfg, Path(args.teacher), resume=not args.fresh, max_iterations=args.iterations)
    print(
        f"done: {result['iterations']} iterations, imitation loss {result['losses'][-1] if result['losses'] else float('nan'):.4f}"
    )
    return 0
