//! A layer's figures (PNG, see `strata_core::run_dir::Figure`): its skills, its
//! discriminator's map, its coverage against a random policy, its curves.

mod canvas;

use crate::discriminator::tanh_gaussian_mean;
use crate::eval::{Evaluator, Paths};
use crate::learner::Learner;
use canvas::{BLACK, Canvas, GREY, LIGHT, Panel, diverging, fmt, hue};
use std::path::{Path, PathBuf};
use strata_actor::env::mujoco::render::{Frame, RenderError, Renderer};
use strata_actor::rollout::{RolloutError, SkillRollouts, Starts};
use strata_actor::state_norm::normalise;
use strata_actor::{EnvError, env};
use strata_core::config::{Config, ConfigError};
use strata_core::env::{EnvConfig, Selector, Wall};
use strata_core::run_dir::{Figure, LayerDir};
use strata_core::task::TaskMetrics;
use strata_core::{EpochMetrics, Rng, SkillPrior};

#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Save(#[from] canvas::CanvasError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Rollout(#[from] RolloutError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

const FIGURE_STREAM: u64 = 201;

/// `learned` and `random` are the evaluation rollouts of the final skills and of the random
/// policy.
pub fn write_all(
    layer: &LayerDir,
    config: &Config,
    learner: &Learner,
    evaluator: &Evaluator,
    learned: &Paths,
    random: &Paths,
    rows: &[EpochMetrics],
) -> Result<(), FigureError> {
    let dir = layer.figures();
    std::fs::create_dir_all(&dir).map_err(|source| FigureError::Io {
        path: dir.clone(),
        source,
    })?;
    let env = env::build(&config.env)?;
    let walls = env.walls();
    let prior = config.skills.prior();

    // Skills: the grid (or the first 16 evaluation skills), 3 stochastic rollouts each.
    let mut skills = prior.grid();
    if skills.is_empty() {
        skills = evaluator.skills().iter().take(16).cloned().collect();
    }
    let repeated: Vec<Vec<f32>> = skills
        .iter()
        .flat_map(|z| std::iter::repeat_n(z.clone(), 3))
        .collect();
    let rollouts = evaluator.rollouts(learner.policy());
    let run = |rollouts: &SkillRollouts| {
        let (mut rng, mut action_rng) = (
            Rng::stream(config.seed, FIGURE_STREAM),
            Rng::stream(config.seed, FIGURE_STREAM + 1),
        );
        rollouts.paths(
            &repeated,
            Starts::Reset(&mut rng),
            Some(&mut action_rng),
            &mut evaluator.lower_rng(),
        )
    };
    let paths = run(&rollouts)?;
    // Fetch with an object: the object's path beside the gripper's (the same rollouts, replayed).
    let object = config.env.parts().iter().any(|p| p.name == "object_pos")
        && config
            .eval
            .part
            .as_ref()
            .is_some_and(|p| p.names() != ["object_pos"]);
    let object_paths = match object {
        true => {
            let part = Selector::new("object_pos", &"object_pos".into(), &config.env)
                .map_err(ConfigError::from)?;
            Some(run(&SkillRollouts {
                part: &part,
                ..rollouts
            })?)
        }
        false => None,
    };
    let colours: Vec<canvas::Rgb> = skills
        .iter()
        .enumerate()
        .map(|(i, z)| skill_colour(prior, z, i, skills.len()))
        .collect();
    // A part of several 3-d points (the hand's fingertips): each point's end position per rollout.
    let points = paths.first().and_then(|p| p.first()).map_or(1, |s| {
        if s.len() >= 6 && s.len() % 3 == 0 {
            s.len() / 3
        } else {
            1
        }
    });
    let extent = extent(
        env.bounds(),
        &[
            &paths,
            learned,
            random,
            object_paths.as_ref().unwrap_or(&Vec::new()),
        ],
        points,
    );

    let mut c = Canvas::new(720, 760);
    let panel = Panel::equal(70.0, 60.0, 620.0, 640.0, extent.0, extent.1);
    draw_walls(&mut c, &panel, &walls);
    for (k, path) in paths.iter().enumerate() {
        if points > 1 {
            for (x, y) in xy_points(&path[path.len() - 1], points) {
                let (x, y) = panel.px(x, y);
                c.dot(x, y, 3.5, colours[k / 3], 0.9);
            }
        } else {
            draw_path(&mut c, &panel, path, colours[k / 3], 2.0);
        }
    }
    for (k, path) in object_paths.iter().flatten().enumerate() {
        draw_path(&mut c, &panel, path, colours[k / 3], 0.8);
    }
    for (x, y) in paths
        .first()
        .and_then(|p| p.first())
        .map(|s| xy_points(s, points))
        .unwrap_or_default()
    {
        let (x, y) = panel.px(x, y);
        c.dot(x, y, 6.0, BLACK, 1.0);
    }
    let base = evaluator.base_steps();
    let steps = if base == config.skills.length {
        String::new()
    } else {
        format!(" ({base} base steps)")
    };
    let what = match (points > 1, object_paths.is_some()) {
        (true, _) => format!(", ends of {points} points"),
        (false, true) => ", thin: object".to_string(),
        _ => String::new(),
    };
    panel.axes(
        &mut c,
        &format!(
            "skills: {} z x 3, T = {}{steps}{what}",
            skills.len(),
            config.skills.length
        ),
    );
    c.save(&layer.figure(Figure::Skills))?;
    skill_frames(layer, config, &rollouts, &skills, evaluator)?;

    // Coverage: evaluation rollouts of the skills beside a uniformly random policy.
    let mut c = Canvas::new(1300, 700);
    for (i, (name, ps)) in [("skills", learned), ("random policy", random)]
        .into_iter()
        .enumerate()
    {
        let p = Panel::equal(
            70.0 + i as f64 * 640.0,
            60.0,
            580.0,
            600.0,
            extent.0,
            extent.1,
        );
        draw_walls(&mut c, &p, &walls);
        for path in ps.iter() {
            for s in path {
                let (x, y) = p.px(s[0] as f64, s.get(1).copied().unwrap_or(0.0) as f64);
                c.dot(
                    x,
                    y,
                    2.0,
                    if i == 0 { [20, 110, 60] } else { [40, 70, 200] },
                    0.6,
                );
            }
        }
        p.axes(&mut c, &format!("{name}: {} cells", evaluator.coverage(ps)));
    }
    c.save(&layer.figure(Figure::Coverage))?;

    discriminator_map(layer, config, learner, extent, &walls)?;
    curves(&layer.figure(Figure::Curves), rows)
}

/// Skills whose rendered frames a MuJoCo layer writes, and frames per skill.
const FRAMED_SKILLS: usize = 8;
const FRAMES_PER_SKILL: usize = 6;

/// `figures/skills/skill-NN.png`: for a MuJoCo environment, a strip of frames of each of the
/// first skills (mean actions, starts drawn from a fixed stream), left to right from start to
/// end. Rendering that fails (no EGL here) costs the layer its strips, never the run: it goes
/// on without them, and says so.
fn skill_frames(
    layer: &LayerDir,
    config: &Config,
    rollouts: &SkillRollouts,
    skills: &[Vec<f32>],
    evaluator: &Evaluator,
) -> Result<(), FigureError> {
    let mut renderer = match Renderer::new(&config.env, 240, 180) {
        Ok(r) => r,
        Err(RenderError::NotMujoco(_)) => return Ok(()),
        Err(e) => {
            tracing::warn!("no rendered skill frames: {e}");
            return Ok(());
        }
    };
    let skills = &skills[..skills.len().min(FRAMED_SKILLS)];
    let mut states: Vec<Vec<Vec<f64>>> = vec![Vec::new(); skills.len()];
    rollouts.visit(
        skills,
        Starts::Reset(&mut Rng::stream(config.seed, FIGURE_STREAM + 2)),
        None,
        &mut evaluator.lower_rng(),
        &mut |i, env| states[i].push(env.state()),
    )?;
    let dir = layer.figures().join("skills");
    std::fs::create_dir_all(&dir).map_err(|source| FigureError::Io {
        path: dir.clone(),
        source,
    })?;
    for (i, path) in states.iter().enumerate() {
        let last = path.len().saturating_sub(1);
        let strip = (0..FRAMES_PER_SKILL)
            .map(|j| renderer.frame(&path[j * last / (FRAMES_PER_SKILL - 1)]))
            .collect::<Result<Vec<_>, _>>()
            .and_then(|frames| match Frame::strip(&frames) {
                Some(strip) => strip.png(),
                None => Err(RenderError::Renderer("frames of different heights".into())),
            });
        let png = match strip {
            Ok(png) => png,
            Err(e) => {
                tracing::warn!("no rendered frames of skill {i}: {e}");
                continue;
            }
        };
        let file = dir.join(format!("skill-{i:02}.png"));
        std::fs::write(&file, png).map_err(|source| FigureError::Io { path: file, source })?;
    }
    Ok(())
}

fn skill_colour(prior: SkillPrior, z: &[f32], i: usize, n: usize) -> canvas::Rgb {
    match (prior, z) {
        (SkillPrior::Continuous { dim: 2 } | SkillPrior::Sphere { dim: 2 }, [a, b]) => {
            let angle = (*b as f64).atan2(*a as f64) / std::f64::consts::TAU;
            hue(
                angle,
                0.45 + 0.55 * ((a * a + b * b).sqrt() as f64 / 1.07).min(1.0),
            )
        }
        _ => hue(i as f64 / n as f64, 0.85),
    }
}

type Extent = ((f64, f64), (f64, f64));

/// The x-y box of the figures: the environment's bounds, or what the paths reach (every
/// point of a several-point part).
fn extent(bounds: Option<Vec<(f32, f32)>>, sets: &[&Paths], points: usize) -> Extent {
    if let Some(b) = bounds {
        let y = b.get(1).copied().unwrap_or((-1.0, 1.0));
        return ((b[0].0 as f64, b[0].1 as f64), (y.0 as f64, y.1 as f64));
    }
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for (x, y) in sets
        .iter()
        .flat_map(|p| p.iter().flatten())
        .flat_map(|s| xy_points(s, points))
    {
        for (k, v) in [x, y].into_iter().enumerate() {
            lo[k] = lo[k].min(v);
            hi[k] = hi[k].max(v);
        }
    }
    let pad = 0.05 * (hi[0] - lo[0]).max(hi[1] - lo[1]).max(0.1);
    ((lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad))
}

/// The x-y of each of `points` 3-d points in `s` (one point: its first two numbers).
fn xy_points(s: &[f32], points: usize) -> Vec<(f64, f64)> {
    match points {
        1 => vec![(s[0] as f64, s.get(1).copied().unwrap_or(0.0) as f64)],
        _ => (0..points)
            .map(|j| (s[3 * j] as f64, s[3 * j + 1] as f64))
            .collect(),
    }
}

fn draw_walls(c: &mut Canvas, p: &Panel, walls: &[Wall]) {
    for w in walls {
        let (x0, y0) = p.px(w.x0 as f64, w.y0 as f64);
        let (x1, y1) = p.px(w.x1 as f64, w.y1 as f64);
        c.line((x0, y0), (x1, y1), 4.0, BLACK, 1.0);
    }
}

fn draw_path(c: &mut Canvas, p: &Panel, path: &[Vec<f32>], colour: canvas::Rgb, width: f64) {
    let pt = |s: &Vec<f32>| p.px(s[0] as f64, s.get(1).copied().unwrap_or(0.0) as f64);
    for w in path.windows(2) {
        let ((x0, y0), (x1, y1)) = (pt(&w[0]), pt(&w[1]));
        c.line((x0, y0), (x1, y1), width, colour, 0.8);
    }
    if let Some(end) = path.last() {
        let (x, y) = pt(end);
        c.dot(x, y, 1.75 * width, colour, 1.0);
    }
}

/// Mean of `q(z|x)` per latent dimension over a grid of states (thesis fig. 6.4b); for a
/// discrete prior, the most likely skill per state.
///
/// The map varies the first two numbers the discriminator sees over the figures' x-y extent,
/// so it is drawn only where those are the coverage coordinates (a nav or maze position, or a
/// filter equal to `eval.part`); the rest comes from a reset state.
fn discriminator_map(
    layer: &LayerDir,
    config: &Config,
    learner: &Learner,
    extent: Extent,
    walls: &[Wall],
) -> Result<(), FigureError> {
    let disc = learner.discriminator();
    let (sees, counts) = (config.disc_selector()?, config.coverage_selector()?);
    let point_env = matches!(config.env, EnvConfig::Nav(_) | EnvConfig::Maze(_));
    if sees != counts && !(point_env && config.discriminator.obs.names() == ["obs"]) {
        return Ok(());
    }
    let obs_dim = sees.dim();
    let mut start_env = env::build(&config.env)?;
    start_env.reset(&mut Rng::stream(config.seed, FIGURE_STREAM + 2));
    let s0 = env::select(&sees, start_env.as_ref());
    let n = 80;
    let (xs, ys) = extent;
    let mut states = Vec::with_capacity(n * n * obs_dim);
    for iy in 0..n {
        for ix in 0..n {
            let mut s = s0.clone();
            s[0] = (xs.0 + (ix as f64 + 0.5) / n as f64 * (xs.1 - xs.0)) as f32;
            if obs_dim > 1 {
                s[1] = (ys.1 - (iy as f64 + 0.5) / n as f64 * (ys.1 - ys.0)) as f32;
            }
            states.extend(normalise(&s, &s0, config.skills.state_norm));
        }
    }
    let out = disc.output_rows(&states, n * n, obs_dim)?;
    let k = disc.prior().input_dim();
    let panels = match disc.prior() {
        SkillPrior::Continuous { dim } | SkillPrior::Sphere { dim } => dim.min(4),
        SkillPrior::Discrete { .. } => 1,
    };
    // METRA's phi has no fixed range: each panel spans its own, low blue to high red.
    let ranges: Vec<(f32, f32)> = (0..k)
        .map(|j| {
            out.iter()
                .skip(j)
                .step_by(k)
                .fold((f32::MAX, f32::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)))
        })
        .collect();
    let mut c = Canvas::new(40 + panels * 520, 600);
    for j in 0..panels {
        let p = Panel::equal(60.0 + j as f64 * 520.0, 60.0, 460.0, 480.0, xs, ys);
        let (cw, ch) = (p.width / n as f64, p.height / n as f64);
        for iy in 0..n {
            for ix in 0..n {
                let row = &out[(iy * n + ix) * k..(iy * n + ix + 1) * k];
                let colour = match disc.prior() {
                    SkillPrior::Continuous { .. } => {
                        diverging(tanh_gaussian_mean(row[j] as f64, disc.sigma()))
                    }
                    SkillPrior::Sphere { .. } => {
                        let (lo, hi) = ranges[j];
                        diverging(2.0 * ((row[j] - lo) / (hi - lo).max(1e-6)) as f64 - 1.0)
                    }
                    SkillPrior::Discrete { count } => {
                        hue(SkillPrior::index_of(row) as f64 / count as f64, 0.9)
                    }
                };
                let (x, y) = (p.left + ix as f64 * cw, p.top + iy as f64 * ch);
                c.fill(x, y, x + cw + 1.0, y + ch + 1.0, colour);
            }
        }
        draw_walls(&mut c, &p, walls);
        let title = match disc.prior() {
            SkillPrior::Continuous { .. } => format!("E[z{}|x] (blue -1, red +1)", j + 1),
            SkillPrior::Sphere { .. } => {
                format!(
                    "phi{}(x), blue {:.1} red {:.1}",
                    j + 1,
                    ranges[j].0,
                    ranges[j].1
                )
            }
            SkillPrior::Discrete { .. } => "argmax q(z|x)".to_string(),
        };
        p.axes(&mut c, &title);
    }
    Ok(c.save(&layer.figure(Figure::Discriminator))?)
}

fn curves(path: &Path, rows: &[EpochMetrics]) -> Result<(), FigureError> {
    type Get = fn(&EpochMetrics) -> Option<f64>;
    let series: [(&str, Get); 8] = [
        ("log q", |m| Some(m.log_q)),
        ("intrinsic reward", |m| Some(m.intrinsic_reward)),
        ("coverage (cells)", |m| m.coverage.map(|c| c as f64)),
        ("alpha", |m| Some(m.alpha)),
        ("discriminator loss", |m| Some(m.disc_loss)),
        ("critic loss", |m| Some(m.critic_loss)),
        ("actor loss", |m| Some(m.actor_loss)),
        ("policy entropy", |m| Some(m.entropy)),
    ];
    panels(path, "epoch", &points(rows, |m| m.epoch as f64, &series))
}

/// A task run's learning curves against base-environment steps.
pub fn task_curves(path: &Path, rows: &[TaskMetrics]) -> Result<(), FigureError> {
    type Get = fn(&TaskMetrics) -> Option<f64>;
    let series: [(&str, Get); 8] = [
        ("success rate", |m| m.success_rate),
        ("evaluation return", |m| Some(m.eval_return)),
        ("training return", |m| m.train_return),
        ("final distance to goal", |m| m.final_distance),
        ("alpha", |m| Some(m.alpha)),
        ("critic loss", |m| Some(m.critic_loss)),
        ("actor loss", |m| Some(m.actor_loss)),
        ("policy entropy", |m| Some(m.entropy)),
    ];
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|source| FigureError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let series = points(rows, |m| m.env_steps as f64, &series);
    panels(path, "env steps", &series)
}

/// Each named series as `(x, y)` points of the rows that have a value.
#[allow(clippy::type_complexity)]
fn points<'a, T>(
    rows: &[T],
    x: fn(&T) -> f64,
    series: &[(&'a str, fn(&T) -> Option<f64>)],
) -> Vec<(&'a str, Vec<(f64, f64)>)> {
    series
        .iter()
        .map(|(name, get)| {
            let pts = rows
                .iter()
                .filter_map(|m| get(m).map(|v| (x(m), v)))
                .collect();
            (*name, pts)
        })
        .collect()
}

/// Up to eight line plots, four to a row, each against `x_label`.
fn panels(
    path: &Path,
    x_label: &str,
    series: &[(&str, Vec<(f64, f64)>)],
) -> Result<(), FigureError> {
    let mut c = Canvas::new(1400, 680);
    for (i, (name, pts)) in series.iter().enumerate() {
        let (col, row) = (i % 4, i / 4);
        let (left, top, w, h) = (
            70.0 + col as f64 * 340.0,
            50.0 + row as f64 * 320.0,
            270.0,
            240.0,
        );
        let x = (
            pts.first().map_or(0.0, |p| p.0),
            pts.last()
                .map_or(1.0, |p| p.0)
                .max(pts.first().map_or(0.0, |p| p.0) + 1.0),
        );
        let (lo, hi) = pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
            (lo.min(p.1), hi.max(p.1))
        });
        let y = if pts.is_empty() {
            (0.0, 1.0)
        } else if hi - lo < 1e-9 {
            (lo - 0.5, hi + 0.5)
        } else {
            (lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        };
        let p = Panel {
            left,
            top,
            width: w,
            height: h,
            x,
            y,
        };
        if y.0 < 0.0 && y.1 > 0.0 {
            let (x0, y0) = p.px(x.0, 0.0);
            c.line((x0, y0), (left + w, y0), 1.0, LIGHT, 1.0);
        }
        for pair in pts.windows(2) {
            let ((x0, y0), (x1, y1)) = (p.px(pair[0].0, pair[0].1), p.px(pair[1].0, pair[1].1));
            c.line((x0, y0), (x1, y1), 2.0, [30, 90, 180], 1.0);
        }
        p.axes(&mut c, name);
        c.text(left + w / 2.0 - 20.0, top + h + 16.0, x_label, 1, GREY);
        if let Some(last) = pts.last() {
            c.text(
                left + 4.0,
                top + 4.0,
                &format!("last {}", fmt(last.1)),
                1,
                GREY,
            );
        }
    }
    Ok(c.save(path)?)
}
