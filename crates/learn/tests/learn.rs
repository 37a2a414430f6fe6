//! The learning maths against hand computations, behaviour cloning, the
//! checkpoint format with every refusal, exact resume, and PPO on Pendulum-v1.

use pedigree_learn::checkpoint::{self, EnvSpec};
use pedigree_learn::pendulum::{Pendulum, EPISODE_STEPS};
use pedigree_learn::ppo::{loss_terms, Minibatch};
use pedigree_learn::runner::{Curricula, EnvStepBuffers, VecEnvironment};
use pedigree_learn::PolicyActor;
use pedigree_learn::{ActorCritic, LearnError, Ppo, RolloutStorage, Runner, RunnerConfig};
use pedigree_proto::{Activation, BlendSchedule, LrSchedule, PolicyConfig, PpoConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind, Tensor};

fn tiny_policy(hidden: usize, init_std: f32) -> PolicyConfig {
    PolicyConfig {
        actor_hidden: vec![hidden],
        critic_hidden: vec![hidden],
        activation: Activation::Tanh,
        init_std,
        ..PolicyConfig::default()
    }
}

fn values(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).unwrap()
}

fn t(v: &[f32], shape: &[i64]) -> Tensor {
    Tensor::from_slice(v).view(shape)
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
        "{what}: {a} vs {b} by hand"
    );
}

#[test]
fn ppo_and_bc_loss_terms_match_a_hand_computation() {
    tch::manual_seed(1);
    let policy = ActorCritic::new(&tiny_policy(4, 0.7), 2, 2, Device::Cpu);
    let obs = t(&[0.1, -0.2, 0.5, 0.3, -1.0, 0.8], &[3, 2]);
    let actions = [0.3f32, -0.1, 1.2, 0.4, -0.5, 0.0];
    let old_lp = [-1.5f32, -2.5, -1.0];
    let old_mu = [0.0f32, 0.1, 0.2, 0.3, -0.2, 0.0];
    let old_sigma = [0.6f32, 0.8, 0.7, 0.7, 0.9, 0.5];
    let old_values = [0.5f32, -0.3, 0.1];
    let returns = [1.0f32, -0.1, -0.5];
    let adv = [1.0f32, -0.5, 0.25];
    let e_mu = [0.2f32, 0.2, 0.0, 0.0, 9.0, 9.0];
    let e_sigma = [0.3f32, 0.4, 0.5, 0.5, 9.0, 9.0];
    let mask = [1.0f32, 1.0, 0.0]; // the third sample has no parent
    let mb = Minibatch {
        obs: obs.shallow_clone(),
        actions: t(&actions, &[3, 2]),
        old_log_probs: t(&old_lp, &[3]),
        old_mu: t(&old_mu, &[3, 2]),
        old_sigma: t(&old_sigma, &[3, 2]),
        old_values: t(&old_values, &[3]),
        returns: t(&returns, &[3]),
        advantages: t(&adv, &[3]),
        expert_mu: t(&e_mu, &[3, 2]),
        expert_sigma: t(&e_sigma, &[3, 2]),
        label_mask: t(&mask, &[3]),
    };
    let cfg = PpoConfig::default();
    let terms = loss_terms(&policy, &mb, &cfg);

    let dist = policy.dist(&obs);
    let mu = values(&dist.mean);
    let sd = values(&dist.std);
    let v = values(&policy.value(&obs));
    let eps = cfg.clip as f64;
    let ln2pi = (2.0 * std::f64::consts::PI).ln();
    let (mut surr, mut vloss, mut ent, mut kl) = (0.0, 0.0, 0.0, 0.0);
    let (mut bc_mu, mut bc_sigma) = (0.0, 0.0);
    for i in 0..3 {
        let mut lp = 0.0;
        for j in 0..2 {
            let k = 2 * i + j;
            let z = (actions[k] as f64 - mu[k]) / sd[k];
            lp += -0.5 * z * z - sd[k].ln() - 0.5 * ln2pi;
            ent += (0.5 + 0.5 * ln2pi + sd[k].ln()) / 3.0;
            let (om, os) = (old_mu[k] as f64, old_sigma[k] as f64);
            kl += ((sd[k] / os).ln() + (os * os + (om - mu[k]).powi(2)) / (2.0 * sd[k] * sd[k])
                - 0.5)
                / 3.0;
            if mask[i] > 0.0 {
                bc_mu += (mu[k] - e_mu[k] as f64).powi(2) / 2.0;
                bc_sigma += (sd[k] - e_sigma[k] as f64).powi(2) / 2.0;
            }
        }
        let ratio = (lp - old_lp[i] as f64).exp();
        let a = adv[i] as f64;
        surr += (-a * ratio).max(-a * ratio.clamp(1.0 - eps, 1.0 + eps)) / 3.0;
        let (ov, r) = (old_values[i] as f64, returns[i] as f64);
        let vc = ov + (v[i] - ov).clamp(-eps, eps);
        vloss += (v[i] - r).powi(2).max((vc - r).powi(2)) / 3.0;
    }
    close(terms.surrogate.double_value(&[]), surr, "surrogate");
    close(terms.value.double_value(&[]), vloss, "value loss");
    close(terms.entropy.double_value(&[]), ent, "entropy");
    close(terms.kl.double_value(&[]), kl, "KL");
    close(terms.bc_mu.double_value(&[]), bc_mu, "L_BC mu");
    close(terms.bc_sigma.double_value(&[]), bc_sigma, "L_BC sigma");
    // The blend: L = w·L_BC + (1 − w)·L_RL, with L_RL = surr + c·KL + β·V − e·H.
    let cfg = PpoConfig {
        kl_coef: 0.5,
        ..cfg
    };
    let rl = surr + 0.5 * kl + cfg.value_coef as f64 * vloss - cfg.entropy_coef as f64 * ent;
    for w in [0.0, 0.3, 1.0] {
        let want = w * (bc_mu + bc_sigma) + (1.0 - w) * rl;
        close(terms.total(&cfg, w).double_value(&[]), want, "total loss");
    }
}

/// Random states `[n, d]`.
fn states(rng: &mut ChaCha8Rng, n: usize, d: usize) -> Vec<f32> {
    (0..n * d).map(|_| rng.random_range(-2.0..2.0)).collect()
}

#[test]
fn pure_bc_makes_the_student_match_the_parents_mean_and_std() {
    let (d, a, n) = (4usize, 2usize, 256usize);
    tch::manual_seed(7);
    let expert = ActorCritic::new(&tiny_policy(16, 0.35), d, a, Device::Cpu);
    tch::manual_seed(8);
    let student = ActorCritic::new(&tiny_policy(32, 1.0), d, a, Device::Cpu);
    let mut learner = Ppo::new(
        student,
        PpoConfig {
            steps_per_env: 1,
            minibatches: 4,
            ..PpoConfig::default()
        },
    );
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let held_out = states(&mut rng, 512, d);
    for _ in 0..150 {
        // A fresh "rollout" of states each iteration, labelled by the parent.
        let raw = states(&mut rng, n, d);
        let mut s = RolloutStorage::new(1, n, d, a);
        let x = t(&raw, &[n as i64, d as i64]);
        let label = expert.infer(&x);
        let own = learner.policy.infer(&x);
        s.obs = Vec::<f32>::try_from(learner.policy.normalize(&x).flatten(0, -1)).unwrap();
        s.raw_obs = raw;
        s.mu = Vec::<f32>::try_from(own.mean.flatten(0, -1)).unwrap();
        s.sigma = Vec::<f32>::try_from(own.std.flatten(0, -1)).unwrap();
        s.expert_mu = Vec::<f32>::try_from(label.mean.flatten(0, -1)).unwrap();
        s.expert_sigma = Vec::<f32>::try_from(label.std.flatten(0, -1)).unwrap();
        s.label_mask.fill(1.0);
        let stats = learner.update(&s, 1.0, &mut rng);
        assert!(stats.bc_mu.is_finite());
    }
    let x = t(&held_out, &[512, d as i64]);
    let (e, s) = (expert.infer(&x), learner.policy.infer(&x));
    let mu_err = (&e.mean - &s.mean).abs().max().double_value(&[]);
    let sd_err = (&e.std - &s.std).abs().max().double_value(&[]);
    let mu_scale = e.mean.abs().mean(Kind::Float).double_value(&[]);
    assert!(
        mu_err < 0.1,
        "max |μ_s − μ_E| = {mu_err} on held-out states (|μ_E| ≈ {mu_scale})"
    );
    assert!(
        sd_err < 0.02,
        "max |σ_s − σ_E| = {sd_err} on held-out states"
    );
}

fn pendulum_ppo() -> PpoConfig {
    PpoConfig {
        steps_per_env: 32,
        epochs: 10,
        minibatches: 8,
        gamma: 0.95,
        lam: 0.95,
        entropy_coef: 0.0,
        learning_rate: 1e-3,
        ..PpoConfig::default()
    }
}

fn runner(
    envs: usize,
    seed: u64,
    ppo: PpoConfig,
    policy: &PolicyConfig,
    schedule: BlendSchedule,
) -> Runner<Pendulum> {
    tch::manual_seed(seed as i64);
    let mut env = Pendulum::new(envs, seed);
    env.reward_scale = 0.1;
    let p = ActorCritic::new(policy, 3, 1, Device::Cpu);
    Runner::new(
        env,
        Ppo::new(p, ppo),
        Vec::new(),
        RunnerConfig {
            run: "test".into(),
            schedule,
            seed,
            code_revision: "test".into(),
            external_parents: Vec::new(),
        },
    )
    .unwrap()
}

fn weights(p: &ActorCritic) -> Vec<(String, Vec<f32>)> {
    let mut v: Vec<(String, Vec<f32>)> =
        p.vs.variables()
            .into_iter()
            .map(|(k, t)| (k, Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()))
            .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn ppo_swings_up_the_pendulum_within_200k_steps() {
    tch::set_num_threads(1);
    let policy = PolicyConfig {
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        activation: Activation::Tanh,
        init_std: 1.0,
        ..PolicyConfig::default()
    };
    let mut r = runner(32, 0, pendulum_ppo(), &policy, BlendSchedule::default());
    let mut curve = Vec::new();
    while r.env_steps() + r.batch_size() as u64 <= 200_000 {
        let rep = r.iterate().unwrap();
        curve.push((rep.env_steps, rep.mean_return));
    }
    // Deterministic evaluation over exactly one episode per env.
    r.env.restart(12345).unwrap();
    let _ = r.env.take_mean_return();
    evaluate(&r.learner.policy, &mut r.env, EPISODE_STEPS as usize).unwrap();
    let ret = r.env.take_mean_return();
    let shown: Vec<String> = curve
        .iter()
        .step_by(20)
        .map(|(s, x)| format!("{s}:{x:.0}"))
        .collect();
    eprintln!(
        "pendulum: eval mean return {ret:.1}; training curve {}",
        shown.join(" ")
    );
    assert!(
        ret > -300.0,
        "mean return {ret:.1} after {} env steps",
        r.env_steps()
    );
}

#[test]
fn checkpoints_leave_the_episodes_in_progress_alone() {
    // Pendulum episodes last 200 steps, 25 iterations of 8: a checkpoint
    // that cut them (as each once did) would leave no episode finished.
    let dir = tempfile::tempdir().unwrap();
    let ppo = PpoConfig {
        steps_per_env: 8,
        epochs: 1,
        minibatches: 2,
        ..pendulum_ppo()
    };
    let policy = tiny_policy(8, 0.8);
    let schedule = BlendSchedule::default();
    let mut plain = runner(2, 3, ppo.clone(), &policy, schedule);
    let mut checkpointed = runner(2, 3, ppo, &policy, schedule);
    // Tests on other threads draw from torch's one generator too.
    tch::no_grad(|| {
        checkpointed
            .learner
            .policy
            .vs
            .copy(&plain.learner.policy.vs)
    })
    .unwrap();
    let mut last = None;
    for i in 0..30 {
        let a = plain.iterate().unwrap();
        let b = checkpointed.iterate().unwrap();
        let path = checkpointed.checkpoint(dir.path(), 1.0).unwrap();
        assert_eq!(
            a.mean_reward.to_bits(),
            b.mean_reward.to_bits(),
            "iteration {i}"
        );
        assert_eq!(
            a.mean_return.to_bits(),
            b.mean_return.to_bits(),
            "iteration {i}"
        );
        assert_eq!(
            a.mean_episode_length.to_bits(),
            b.mean_episode_length.to_bits(),
            "iteration {i}"
        );
        last = Some((path, b));
    }
    let (path, b) = last.unwrap();
    assert_eq!(
        b.mean_episode_length, 200.0,
        "episodes ran their whole length"
    );
    // Each checkpoint keeps its episodes until a newer one has its own.
    let kept: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".pendulum"))
        .collect();
    assert_eq!(kept, vec!["ckpt_000030.pendulum".to_string()]);
    assert!(path.ends_with("ckpt_000030.json"));
}

#[test]
fn a_checkpoint_whose_episodes_are_gone_resumes_on_fresh_episodes() {
    let dir = tempfile::tempdir().unwrap();
    let ppo = PpoConfig {
        steps_per_env: 4,
        epochs: 1,
        minibatches: 1,
        ..pendulum_ppo()
    };
    let policy = tiny_policy(8, 0.8);
    let mut a = runner(2, 4, ppo.clone(), &policy, BlendSchedule::default());
    a.iterate().unwrap();
    let first = a.checkpoint(dir.path(), 1.0).unwrap();
    a.iterate().unwrap();
    a.checkpoint(dir.path(), 1.0).unwrap();
    assert!(!dir.path().join("ckpt_000001.pendulum").exists());
    let spec = a.env.spec();
    let loaded = checkpoint::load(&first, &spec, Device::Cpu).unwrap();
    let mut learner = Ppo::new(loaded.policy, ppo);
    let train = checkpoint::restore_training(&loaded.manifest, &loaded.path, &mut learner).unwrap();
    let mut b = runner(2, 4, learner.cfg.clone(), &policy, BlendSchedule::default());
    b.learner = learner;
    b.resume(&train, dir.path(), 1, 8).unwrap();
    b.iterate().unwrap();

    // A file that is there but not what the manifest says is refused.
    let second = dir.path().join("ckpt_000002.json");
    let loaded = checkpoint::load(&second, &spec, Device::Cpu).unwrap();
    let mut learner = Ppo::new(loaded.policy, b.learner.cfg.clone());
    let train = checkpoint::restore_training(&loaded.manifest, &loaded.path, &mut learner).unwrap();
    std::fs::write(dir.path().join("ckpt_000002.pendulum"), b"{}").unwrap();
    let mut c = runner(2, 4, learner.cfg.clone(), &policy, BlendSchedule::default());
    let err = c.resume(&train, dir.path(), 2, 16).unwrap_err().to_string();
    assert!(err.contains("ckpt_000002.pendulum"), "{err}");
    assert!(err.contains("truncated or overwritten"), "{err}");
}

#[test]
fn resume_from_a_checkpoint_continues_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let ppo = PpoConfig {
        steps_per_env: 8,
        epochs: 2,
        minibatches: 2,
        ..pendulum_ppo()
    };
    let policy = tiny_policy(8, 0.8);
    let schedule = BlendSchedule::default();
    let mut a = runner(4, 5, ppo.clone(), &policy, schedule);
    for _ in 0..2 {
        a.iterate().unwrap();
    }
    let ckpt = a.checkpoint(dir.path(), 1.0).unwrap();
    let tail_a: Vec<_> = (0..3).map(|_| a.iterate().unwrap()).collect();

    let spec = a.env.spec();
    let loaded = checkpoint::load(&ckpt, &spec, Device::Cpu).unwrap();
    let (iteration, env_steps) = (
        loaded.manifest.provenance.iteration,
        loaded.manifest.provenance.env_steps,
    );
    assert_eq!((iteration, env_steps), (2, 2 * 8 * 4));
    let (manifest, path) = (loaded.manifest, loaded.path);
    let mut learner = Ppo::new(loaded.policy, ppo.clone());
    let train = checkpoint::restore_training(&manifest, &path, &mut learner).unwrap();
    let mut env = Pendulum::new(4, 5);
    env.reward_scale = 0.1;
    let mut b = Runner::new(
        env,
        learner,
        Vec::new(),
        RunnerConfig {
            run: "test".into(),
            schedule,
            seed: 5,
            code_revision: "test".into(),
            external_parents: Vec::new(),
        },
    )
    .unwrap();
    b.resume(&train, dir.path(), iteration, env_steps).unwrap();
    let tail_b: Vec<_> = (0..3).map(|_| b.iterate().unwrap()).collect();
    for (x, y) in tail_a.iter().zip(&tail_b) {
        assert_eq!(x.iteration, y.iteration);
        assert_eq!(
            x.mean_reward.to_bits(),
            y.mean_reward.to_bits(),
            "reward curve"
        );
        assert_eq!(x.update.surrogate.to_bits(), y.update.surrogate.to_bits());
        assert_eq!(
            x.update.learning_rate.to_bits(),
            y.update.learning_rate.to_bits()
        );
    }
    assert_eq!(weights(&a.learner.policy), weights(&b.learner.policy));
}

#[test]
fn checkpoints_round_trip_and_refuse_what_does_not_fit() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = runner(
        2,
        9,
        PpoConfig {
            steps_per_env: 4,
            minibatches: 2,
            ..PpoConfig::default()
        },
        &tiny_policy(8, 0.5),
        BlendSchedule::default(),
    );
    r.iterate().unwrap();
    let path = r.checkpoint(dir.path(), 0.5).unwrap();
    let spec = r.env.spec();
    let loaded = checkpoint::load(&path, &spec, Device::Cpu).unwrap();
    assert_eq!(weights(&loaded.policy), weights(&r.learner.policy));
    assert_eq!(loaded.manifest.provenance.iteration, 1);
    assert!(
        loaded.manifest.normalizer_count > 0.0,
        "the normaliser travels with the weights"
    );
    // The folder's latest.json names the same checkpoint.
    let latest = checkpoint::load(dir.path(), &spec, Device::Cpu).unwrap();
    assert_eq!(latest.manifest, loaded.manifest);

    let refused = |p: &std::path::Path, s: &EnvSpec| match checkpoint::load(p, s, Device::Cpu) {
        Ok(_) => panic!("a bad checkpoint loaded"),
        Err(e) => e,
    };
    let e = refused(
        &path,
        &EnvSpec {
            obs_dim: 4,
            ..spec.clone()
        },
    );
    assert!(
        matches!(&e, LearnError::Mismatch { field, .. } if field == "spec.obs_dim"),
        "{e}"
    );
    let e = refused(
        &path,
        &EnvSpec {
            layout_hash: Some("00ff".into()),
            ..spec.clone()
        },
    );
    assert!(e.to_string().contains("spec.layout_hash"), "{e}");

    let weights_file = dir.path().join(&loaded.manifest.weights.file);
    let good = std::fs::read(&weights_file).unwrap();
    std::fs::write(&weights_file, &good[..good.len() / 2]).unwrap();
    let e = refused(&path, &spec);
    assert!(e.to_string().contains("truncated"), "{e}");
    let mut flipped = good.clone();
    let last = flipped.len() - 1;
    flipped[last] ^= 0x01;
    std::fs::write(&weights_file, &flipped).unwrap();
    let e = refused(&path, &spec);
    assert!(e.to_string().contains("sha256"), "{e}");
    std::fs::write(&weights_file, &good).unwrap();

    let text = std::fs::read_to_string(&path).unwrap();
    let other = dir.path().join("v2.json");
    std::fs::write(
        &other,
        text.replace("\"format_version\": 1", "\"format_version\": 2"),
    )
    .unwrap();
    let e = refused(&other, &spec);
    assert!(e.to_string().contains("format_version"), "{e}");
    std::fs::write(&other, &text[..text.len() / 2]).unwrap();
    let e = refused(&other, &spec);
    assert!(e.to_string().contains("not valid JSON"), "{e}");
    // A manifest whose architecture disagrees with its weights.
    std::fs::write(
        &other,
        text.replace(
            "\"critic_hidden\": [\n      8\n    ]",
            "\"critic_hidden\": [\n      9\n    ]",
        ),
    )
    .unwrap();
    let e = refused(&other, &spec);
    assert!(e.to_string().contains("shape"), "{e}");
    // Still loads after all that: nothing stored was damaged.
    checkpoint::load(&path, &spec, Device::Cpu).unwrap();
}

#[test]
fn the_runner_logs_the_schedules_weight_each_iteration() {
    let mut r = runner(
        2,
        3,
        PpoConfig {
            steps_per_env: 4,
            minibatches: 1,
            epochs: 1,
            lr_schedule: LrSchedule::Fixed,
            ..PpoConfig::default()
        },
        &tiny_policy(4, 1.0),
        BlendSchedule::Exp { lambda: 0.5 },
    );
    for i in 0..4 {
        let rep = r.iterate().unwrap();
        assert_eq!(rep.update.bc_weight, 0.5f64.powi(i));
        // No expert labels anything here: L_BC is 0, never NaN.
        assert_eq!(rep.update.bc_mu, 0.0);
    }
}

#[test]
fn every_sigma_parameterisation_starts_at_init_std_and_learns() {
    use pedigree_proto::StdParam;
    for (std_param, state_dependent) in [
        (StdParam::Scalar, false),
        (StdParam::Log, false),
        (StdParam::Scalar, true),
    ] {
        let cfg = PolicyConfig {
            std_param,
            state_dependent_std: state_dependent,
            ..tiny_policy(8, 0.3)
        };
        tch::manual_seed(2);
        let p = ActorCritic::new(&cfg, 3, 2, Device::Cpu);
        let x = Tensor::randn([5, 3], (Kind::Float, Device::Cpu));
        let sd = p.dist(&x).std;
        assert_eq!(sd.size(), [5, 2]);
        let err = (sd - 0.3).abs().max().double_value(&[]);
        assert!(
            err < 1e-6,
            "{std_param:?}/{state_dependent}: σ starts {err} off init_std"
        );
        // σ receives gradient through whichever parameters hold it.
        let loss = p.dist(&x).std.sum(Kind::Float);
        loss.backward();
        let with_grad = p
            .trainable()
            .iter()
            .filter(|(n, t)| {
                n.contains("std")
                    && t.grad().defined()
                    && t.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0
            })
            .count();
        assert!(
            with_grad > 0,
            "{std_param:?}/{state_dependent}: no σ parameter got a gradient"
        );
    }
}

/// Runs `policy` on `env` for `steps` steps with its mean action (the env,
/// one segment in this process, keeps its own scores: read them with
/// [`Curricula`]).
fn evaluate<E: VecEnvironment>(
    policy: &ActorCritic,
    env: &mut E,
    steps: usize,
) -> Result<(), LearnError> {
    assert_eq!(env.segments().len(), 1, "a one-segment env");
    let spec = env.spec();
    let n = env.num_envs();
    let mut actor = PolicyActor::mean(policy);
    let mut obs = vec![0.0f32; n * spec.obs_dim];
    let mut next = obs.clone();
    let mut actions = vec![0.0f32; n * spec.action_dim];
    let mut reward = vec![0.0f32; n];
    let (mut term, mut trunc) = (vec![0u8; n], vec![0u8; n]);
    env.observe(&mut obs)?;
    for _ in 0..steps {
        actor.act(&obs, &mut actions);
        env.wait_step(
            &actions,
            EnvStepBuffers {
                obs: &mut next,
                reward: &mut reward,
                terminated: &mut term,
                truncated: &mut trunc,
            },
        )?;
        std::mem::swap(&mut obs, &mut next);
    }
    Ok(())
}
