//! The dashboard's skill explorer, answered in the coordinator's process: the run's frozen
//! layers roll the skill out ([`strata_learner::explore`]), and MuJoCo's renderer draws
//! the frames.

use std::path::Path;
use strata_actor::env::mujoco::render::RenderError;
use strata_coordinator::explore::{ExploreError, Explorer, Rollout, RolloutRequest};
use strata_learner::explore::skill_path;
use strata_learner::run::RunError;

pub struct RunExplorer;

impl Explorer for RunExplorer {
    fn rollout(&self, run_dir: &Path, request: &RolloutRequest) -> Result<Rollout, ExploreError> {
        let _span = tracing::info_span!("explore", run_dir = %run_dir.display()).entered();
        let rolled = skill_path(run_dir, request.layer, &request.z, request.start.as_deref())
            .map_err(|e| match e {
                RunError::Layer(m) => ExploreError::Invalid(m),
                RunError::NotARun(_) => ExploreError::NotFound(e.to_string()),
                e => ExploreError::Failed(e.to_string()),
            })?;
        let failed = |e: RenderError| ExploreError::Failed(e.to_string());
        // The page asks every run for frames; nav and maze paths are drawn instead.
        let frames = match rolled.frames(request.frames, request.size) {
            Err(RenderError::NotMujoco(_)) => Vec::new(),
            frames => frames.map_err(failed)?,
        };
        let pngs = frames
            .iter()
            .map(|(_, f)| f.png())
            .collect::<Result<_, _>>()
            .map_err(failed)?;
        Ok(Rollout {
            path: rolled.path,
            frame_steps: frames.iter().map(|(t, _)| *t).collect(),
            frames: pngs,
        })
    }
}
