//! Frames of the MuJoCo environments: MuJoCo's own renderer in an offscreen EGL context
//! (Mesa's software device where there is no GPU: Debian's `libegl1`, `libegl-mesa0` and
//! `libgl1-mesa-dri`), for the dashboard's skill explorer and the per-skill figures.
//!
//! A renderer keeps an environment of its own and draws the states it is given, so frames
//! can be made of any rollout's recorded states, after the fact and on another thread.

use crate::env::{self, EnvError, Environment};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use strata_core::Rng;
use strata_core::env::{EnvConfig, EnvKind};

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("the {0} environment is not a MuJoCo scene; its paths are drawn as figures instead")]
    NotMujoco(EnvKind),
    #[error(
        "offscreen rendering failed (MuJoCo renders through EGL: Debian's libegl1, \
         libegl-mesa0 and libgl1-mesa-dri give a software device): {0}"
    )]
    Renderer(String),
    #[error(transparent)]
    Env(#[from] EnvError),
}

impl From<RendererError> for RenderError {
    fn from(e: RendererError) -> Self {
        Self::Renderer(e.to_string())
    }
}

/// One RGB image, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Frame {
    /// The frame as a PNG file's bytes.
    pub fn png(&self) -> Result<Vec<u8>, RenderError> {
        let mut bytes = Vec::new();
        let mut encoder = png::Encoder::new(&mut bytes, self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let encoded = encoder
            .write_header()
            .and_then(|mut w| w.write_image_data(&self.rgb));
        encoded.map_err(|e| RenderError::Renderer(format!("encoding a PNG: {e}")))?;
        Ok(bytes)
    }

    /// Frames side by side, left to right (the same height each).
    pub fn strip(frames: &[Frame]) -> Option<Frame> {
        let first = frames.first()?;
        let (h, width) = (first.height, frames.iter().map(|f| f.width).sum::<u32>());
        if frames.iter().any(|f| f.height != h) {
            return None;
        }
        let mut rgb = Vec::with_capacity(3 * (width * h) as usize);
        for row in 0..h as usize {
            for f in frames {
                let w = 3 * f.width as usize;
                rgb.extend_from_slice(&f.rgb[row * w..(row + 1) * w]);
            }
        }
        Some(Frame {
            width,
            height: h,
            rgb,
        })
    }
}

/// An offscreen renderer for one environment's states.
pub struct Renderer {
    kind: EnvKind,
    env: Box<dyn Environment>,
    gl: MjRenderer,
    width: u32,
    height: u32,
}

impl Renderer {
    /// A renderer of `width` x `height` frames (at most the model's offscreen buffer, 640 x
    /// 480 by default) for the environment `config` describes, with a camera that frames its
    /// body as gymnasium's does.
    pub fn new(config: &EnvConfig, width: u32, height: u32) -> Result<Self, RenderError> {
        let mut env = env::build(config)?;
        let data = env
            .mujoco_data()
            .ok_or(RenderError::NotMujoco(config.kind()))?;
        let model = data.model();
        let camera = camera(config, model);
        let gl = MjRenderer::builder()
            .width(width)
            .height(height)
            .rgb(true)
            .depth(false)
            .camera(camera)
            .build(model)?;
        Ok(Self {
            kind: config.kind(),
            env,
            gl,
            width,
            height,
        })
    }

    /// The scene in `state` (an environment state, as [`Environment::state`] gives it).
    pub fn frame(&mut self, state: &[f64]) -> Result<Frame, RenderError> {
        // A fresh episode first, as rollouts from a given state do (an environment may keep
        // more than its state vector).
        self.env.reset(&mut Rng::new(0));
        self.env.set_state(state)?;
        let data = self
            .env
            .mujoco_data()
            .ok_or(RenderError::NotMujoco(self.kind))?;
        self.gl.sync_data(data)?;
        self.gl.render()?;
        // Rows top to bottom already (the renderer turns OpenGL's the right way up).
        let rgb = self
            .gl
            .rgb_flat()
            .ok_or_else(|| RenderError::Renderer("the renderer gave no RGB image".into()))?
            .to_vec();
        Ok(Frame {
            width: self.width,
            height: self.height,
            rgb,
        })
    }
}

/// gymnasium's default view of each body: the Fetch table from the front left, the hand
/// from above its palm, the Ant and the cheetah followed by a camera on their torso.
fn camera(config: &EnvConfig, model: &MjModel) -> MjvCamera {
    let free = |lookat: [f64; 3], distance: f64, azimuth: f64, elevation: f64| {
        let mut c = MjvCamera::new_free(model);
        c.lookat = lookat;
        c.distance = distance;
        c.azimuth = azimuth;
        c.elevation = elevation;
        c
    };
    match config {
        EnvConfig::FetchReach(_)
        | EnvConfig::FetchPush(_)
        | EnvConfig::FetchSlide(_)
        | EnvConfig::FetchPickAndPlace(_) => free([1.3, 0.75, 0.55], 2.5, 132.0, -14.0),
        EnvConfig::HandReach(_) => free([1.0, 0.96, 0.14], 0.5, 55.0, -25.0),
        _ => {
            // Body 1 is the torso in both locomotion models.
            let mut c = MjvCamera::new_tracking(1);
            c.distance = 4.0;
            c.azimuth = 90.0;
            c.elevation = -20.0;
            c
        }
    }
}
