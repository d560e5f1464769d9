//! The MuJoCo environments against MuJoCo itself: layouts, determinism, and the physics
//! doing what the actions ask.

use super::*;
use crate::env::Environment;
use crate::rollout::{Collector, RolloutConfig};
use strata_core::config::LogStd;
use strata_core::env::{AntConfig, EnvConfig, FetchConfig, FetchTask, HalfCheetahConfig, Selector};
use strata_core::{Rng, SkillPrior};
use strata_nn::Policy;

fn fetch(task: FetchTask) -> Fetch {
    Fetch::new(task).unwrap()
}

fn site_xpos(sim: &Sim, name: &str) -> [f64; 3] {
    let id = sim
        .model()
        .name_to_id(MjtObjBase::mjOBJ_SITE, name)
        .unwrap();
    sim.data.site_xpos()[id]
}

fn close(a: &[f32], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(&x, &y)| (x as f64 - y).abs() <= tol)
}

#[test]
fn fetch_observations_have_gymnasium_roboticss_layout() {
    for (task, dim) in [
        (FetchTask::Reach, 10),
        (FetchTask::Push, 25),
        (FetchTask::Slide, 25),
        (FetchTask::PickAndPlace, 25),
    ] {
        let mut env = fetch(task);
        assert_eq!((env.obs_dim(), env.action_dim()), (dim, 4), "{task:?}");
        let obs = env.reset(&mut Rng::new(3));
        assert_eq!(obs.len(), dim);
        for _ in 0..3 {
            env.step(&[0.3, -0.2, 0.1, 1.0]);
        }
        let obs = env.observe();
        let grip = site_xpos(&env.sim, "robot0:grip");
        assert!(
            close(&obs[0..3], &grip, 1e-6),
            "{task:?}: grip_pos is obs[0..3]"
        );
        let f = env.features();
        if task == FetchTask::Reach {
            assert!(
                close(&f, &[grip, grip].concat(), 1e-6),
                "Reach: achieved goal = gripper"
            );
            continue;
        }
        let object = site_xpos(&env.sim, "object0");
        assert!(
            close(&obs[3..6], &object, 1e-6),
            "{task:?}: object_pos is obs[3..6]"
        );
        let rel: Vec<f64> = (0..3).map(|i| object[i] - grip[i]).collect();
        assert!(close(&obs[6..9], &rel, 1e-5), "{task:?}: object_rel_pos");
        assert!(
            close(&f, &[object, grip, object].concat(), 1e-6),
            "{task:?}: features achieved_goal, gripper_pos, object_pos"
        );
        // gripper_state: the two finger joints' positions.
        let fingers: Vec<f64> = [
            "robot0:r_gripper_finger_joint",
            "robot0:l_gripper_finger_joint",
        ]
        .iter()
        .map(|n| env.sim.data.qpos()[env.sim.qpos_adr(env.sim.joint(n).unwrap())])
        .collect();
        let mut got = obs[9..11].to_vec();
        got.sort_by(f32::total_cmp);
        let mut want = fingers.clone();
        want.sort_by(f64::total_cmp);
        assert!(
            close(&got, &want, 1e-6),
            "{task:?}: gripper_state {got:?} vs finger joints {want:?}"
        );
    }
}

#[test]
fn fetch_is_deterministic_under_a_seed_and_the_seed_places_the_object() {
    let run = |seed: u64| {
        let mut env = fetch(FetchTask::Push);
        let mut rng = Rng::new(seed);
        let mut obs = vec![env.reset(&mut rng)];
        for t in 0..20 {
            let a = [(t as f32 * 0.3).sin(), (t as f32 * 0.7).cos(), -0.2, 0.5];
            obs.push(env.step(&a));
        }
        obs
    };
    assert_eq!(run(11), run(11));
    let (a, b) = (run(11), run(12));
    assert_ne!(
        a[0][3..5],
        b[0][3..5],
        "another seed, another object position"
    );
    // The object starts within obj_range of the gripper and at least 0.1 m from it.
    for seed in 0..20 {
        let o = &run(seed)[0];
        let d = ((o[6] as f64).powi(2) + (o[7] as f64).powi(2)).sqrt();
        assert!(
            (0.1..=0.15 * 2f64.sqrt() + 1e-6).contains(&d),
            "seed {seed}: object {d} m from the gripper"
        );
    }
}

#[test]
fn a_fetch_action_moves_the_gripper_the_way_it_points() {
    let mut env = fetch(FetchTask::Reach);
    for (axis, sign) in [(0, 1.0f32), (1, -1.0), (2, 1.0)] {
        let start = env.reset(&mut Rng::new(0));
        let mut a = [0.0f32; 4];
        a[axis] = sign;
        for _ in 0..10 {
            env.step(&a);
        }
        let end = env.observe();
        for i in 0..3 {
            let moved = end[i] - start[i];
            if i == axis {
                // 10 steps of 0.05 m asked for; the weld lags a little behind the mocap.
                assert!(moved * sign > 0.2, "axis {axis}: moved {moved}");
            } else {
                assert!(
                    moved.abs() < 0.05,
                    "axis {axis} also moved axis {i} by {moved}"
                );
            }
        }
    }
}

#[test]
fn the_push_object_stays_on_the_table_under_a_no_op() {
    let mut env = fetch(FetchTask::Push);
    let start = env.reset(&mut Rng::new(5));
    for _ in 0..50 {
        env.step(&[0.0; 4]);
    }
    let end = env.observe();
    assert!(
        (end[5] - 0.425).abs() < 0.01,
        "object z {} (the table top is at 0.4, the block's half height 0.025)",
        end[5]
    );
    assert!(
        (end[3] - start[3]).abs() < 1e-3 && (end[4] - start[4]).abs() < 1e-3,
        "the object slid: {:?} -> {:?}",
        &start[3..6],
        &end[3..6]
    );
    assert!(!env.diverged());
}

#[test]
fn hand_reach_observes_joints_velocities_and_fingertips() {
    let mut env = HandReach::new().unwrap();
    assert_eq!((env.obs_dim(), env.action_dim()), (63, 20));
    let first = env.reset(&mut Rng::new(1));
    assert_eq!(
        first,
        env.reset(&mut Rng::new(2)),
        "HandReach always starts in the same pose"
    );
    let a: Vec<f32> = (0..20)
        .map(|i| if i % 2 == 0 { 0.8 } else { -0.8 })
        .collect();
    for _ in 0..5 {
        env.step(&a);
    }
    let obs = env.observe();
    let tips: Vec<f64> = [
        "robot0:S_fftip",
        "robot0:S_mftip",
        "robot0:S_rftip",
        "robot0:S_lftip",
        "robot0:S_thtip",
    ]
    .iter()
    .flat_map(|n| site_xpos(&env.sim, n))
    .collect();
    assert!(close(&obs[48..63], &tips, 1e-6));
    assert!(close(&env.features(), &tips, 1e-6));
    assert_ne!(obs[..24], first[..24], "absolute control moved the joints");
}

#[test]
fn ant_reports_its_torso_xy_outside_the_observation() {
    let mut env = Locomotion::ant(&AntConfig::default()).unwrap();
    assert_eq!((env.obs_dim(), env.action_dim()), (105, 8));
    env.reset(&mut Rng::new(4));
    for t in 0..40 {
        env.step(&[(t as f32).sin(), 1.0, -1.0, 0.5, -0.5, 1.0, 0.0, -1.0]);
    }
    let sim = &env.sim;
    let root = sim.qpos_adr(sim.joint("root").unwrap());
    let qpos = &sim.data.qpos()[root..root + 3];
    let features = env.features();
    let xy = &features[..2];
    assert!(
        close(xy, &qpos[..2], 1e-6),
        "xy {xy:?} vs the torso's free joint {qpos:?}"
    );
    // `body_xy`: the torso body's frame, computed one substep earlier, which agrees with the
    // free joint to within that substep.
    let xpos = sim.data.xpos()[sim.body("torso").unwrap()];
    assert!(
        close(&features[2..], &xpos[..2], 1e-6),
        "{features:?} vs torso {xpos:?}"
    );
    assert!(close(xy, &xpos[..2], 1e-3), "xy {xy:?} vs torso {xpos:?}");
    assert!(xy[0].abs() + xy[1].abs() > 0.01, "the ant moved: {xy:?}");
    let obs = env.observe();
    assert!(
        close(&obs[..1], &qpos[2..3], 1e-6),
        "the observation starts at the torso z"
    );
    assert!(
        obs[27..].iter().all(|f| f.abs() <= 1.0),
        "contact forces are clipped"
    );
    assert_eq!(
        Locomotion::ant(&AntConfig {
            contact_forces: false,
            ..Default::default()
        })
        .unwrap()
        .observe()
        .len(),
        27
    );
    let mut cheetah = Locomotion::half_cheetah(&HalfCheetahConfig::default()).unwrap();
    assert_eq!((cheetah.observe().len(), cheetah.action_dim()), (17, 6));
    for _ in 0..20 {
        cheetah.step(&[1.0, -1.0, 1.0, -1.0, 1.0, -1.0]);
    }
    assert_eq!(cheetah.features()[0], cheetah.sim.data.qpos()[0] as f32);
}

#[test]
fn a_saved_state_continues_exactly() {
    let mut env = fetch(FetchTask::PickAndPlace);
    env.reset(&mut Rng::new(8));
    for _ in 0..7 {
        env.step(&[0.5, 0.5, -0.5, -1.0]);
    }
    let saved = env.state();
    let a = [-0.3, 0.2, 0.4, 1.0];
    let expected: Vec<Vec<f32>> = (0..5).map(|_| env.step(&a)).collect();
    let mut other = fetch(FetchTask::PickAndPlace);
    other.set_state(&saved).unwrap();
    let got: Vec<Vec<f32>> = (0..5).map(|_| other.step(&a)).collect();
    assert_eq!(got, expected);
    assert!(other.set_state(&saved[1..]).is_err());
    // Right after a reset, and for a body that reads contact forces.
    let mut ant = Locomotion::ant(&AntConfig::default()).unwrap();
    for saved_after_steps in [0, 3] {
        ant.reset(&mut Rng::new(9));
        for _ in 0..saved_after_steps {
            ant.step(&[0.5; 8]);
        }
        let saved = ant.state();
        let expected: Vec<Vec<f32>> = (0..4).map(|_| ant.step(&[-0.5; 8])).collect();
        let mut other = Locomotion::ant(&AntConfig::default()).unwrap();
        other.set_state(&saved).unwrap();
        assert_eq!(
            (0..4).map(|_| other.step(&[-0.5; 8])).collect::<Vec<_>>(),
            expected
        );
    }
}

#[test]
fn diverged_physics_ends_the_episode_and_never_reaches_the_batch() {
    let env_config = EnvConfig::FetchPush(FetchConfig::default());
    let mut envs: Vec<Box<dyn Environment>> = (0..2)
        .map(|_| crate::env::build(&env_config).unwrap())
        .collect();
    let disc = Selector::new("discriminator.obs", &"gripper_pos".into(), &env_config).unwrap();
    let rollout = RolloutConfig {
        skill_length: 5,
        episode_length: 10,
        state_norm: true,
        disc,
        env_threads: 2,
    };
    envs[0].reset(&mut Rng::new(0));
    let mut collector = Collector::from_envs(
        envs,
        Default::default(),
        SkillPrior::Continuous { dim: 2 },
        rollout,
        Rng::new(1),
    );
    let mut rng = Rng::new(2);
    let policy = Policy::new(25 + 2, 4, &[16], LogStd::default(), 1.0, &mut rng).unwrap();
    // Poison env 0's first position (after the step flag and the time): MuJoCo meets the
    // NaN in its next step.
    let env = collector.env_mut(0);
    let mut state = env.state();
    state[2] = f64::NAN;
    env.set_state(&state).unwrap();
    let batch = collector.collect(&policy, 20, 0).unwrap();
    assert_eq!(batch.len(), 20);
    assert_eq!(batch.disc_dim, 3);
    assert!(
        batch
            .obs
            .iter()
            .chain(&batch.next_obs)
            .chain(&batch.disc_obs)
            .chain(&batch.disc_next)
            .all(|v| v.is_finite())
    );
    assert_eq!(collector.diverged_episodes(), 1);
}

#[test]
fn environment_threads_do_not_change_what_is_collected() {
    let env = EnvConfig::FetchPickAndPlace(FetchConfig::default());
    let collect = |threads: usize| {
        let disc = Selector::new("discriminator.obs", &"obs".into(), &env).unwrap();
        let rollout = RolloutConfig {
            skill_length: 4,
            episode_length: 6,
            state_norm: true,
            disc,
            env_threads: threads,
        };
        let mut c = Collector::new(
            &env,
            5,
            Default::default(),
            SkillPrior::Continuous { dim: 2 },
            rollout,
            Rng::new(3),
        )
        .unwrap();
        let policy =
            Policy::new(25 + 2, 4, &[16], LogStd::default(), 1.0, &mut Rng::new(4)).unwrap();
        c.collect(&policy, 30, 0).unwrap()
    };
    let one = collect(1);
    assert_eq!(collect(2), one);
    assert_eq!(collect(3), one);
}

#[test]
fn a_rendered_fetch_frame_shows_the_arm_moving() {
    use super::render::{Frame, Renderer};
    let config = EnvConfig::FetchPush(FetchConfig::default());
    // EGL and Mesa from Debian: scripts/setup-test-deps.sh installs them.
    assert!(
        std::path::Path::new("/usr/share/glvnd/egl_vendor.d/50_mesa.json").exists(),
        "Mesa's EGL is missing: scripts/setup-test-deps.sh installs it"
    );
    let mut renderer = Renderer::new(&config, 240, 180).unwrap();
    let mut env = fetch(FetchTask::Push);
    env.reset(&mut Rng::new(3));
    let before = env.state();
    // A skill that moves: the gripper pushed forward and to the side for 10 steps.
    for _ in 0..10 {
        env.step(&[1.0, 0.6, 0.0, 0.0]);
    }
    let after = env.state();
    let (a, b) = (
        renderer.frame(&before).unwrap(),
        renderer.frame(&after).unwrap(),
    );
    assert_eq!((a.width, a.height, a.rgb.len()), (240, 180, 240 * 180 * 3));
    // Not blank: many colours, and light and dark (the table, the arm, the floor).
    let colours: std::collections::HashSet<&[u8]> = a.rgb.chunks(3).collect();
    assert!(colours.len() > 200, "{} colours", colours.len());
    let luma: Vec<u32> = a
        .rgb
        .chunks(3)
        .map(|p| p.iter().map(|&c| c as u32).sum())
        .collect();
    let (lo, hi) = (luma.iter().min().unwrap(), luma.iter().max().unwrap());
    assert!(hi - lo > 300, "brightness from {lo} to {hi}");
    // The arm moved: a part of the picture changed, not all of it.
    let changed = a
        .rgb
        .chunks(3)
        .zip(b.rgb.chunks(3))
        .filter(|(p, q)| p.iter().zip(q.iter()).any(|(x, y)| x.abs_diff(*y) > 24))
        .count() as f64
        / (240.0 * 180.0);
    assert!(
        (0.005..0.5).contains(&changed),
        "{:.1} % of the pixels changed",
        100.0 * changed
    );
    assert_eq!(
        renderer.frame(&before).unwrap(),
        a,
        "the same state draws the same frame"
    );
    let strip = Frame::strip(&[a, b]).unwrap();
    assert_eq!((strip.width, strip.height), (480, 180));
    let png = strip.png().unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/render");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("fetch-push-moving.png"), png).unwrap();
}
