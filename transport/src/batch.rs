//! What travels from actors to the learner: batches of transitions.

/// A batch of transitions `(x, z, a, x', d, d', done, steps_left)`, each field row-major
/// with one row per transition.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransitionBatch {
    pub obs_dim: usize,
    pub skill_dim: usize,
    pub action_dim: usize,
    /// Width of `disc_obs` and `disc_next`.
    pub disc_dim: usize,
    /// The (state-normalised) observation the action was chosen in.
    pub obs: Vec<f32>,
    pub skill: Vec<f32>,
    pub action: Vec<f32>,
    /// The (state-normalised, same `s0`) observation the action led to.
    pub next_obs: Vec<f32>,
    /// What the discriminator sees of the state the action was chosen in (METRA's `phi(s)`
    /// needs it; `discriminator.obs` can name parts the observation leaves out).
    pub disc_obs: Vec<f32>,
    /// What the discriminator sees of the state the action led to (`discriminator.obs`,
    /// normalised by the same `s0`); `next_obs` itself unless a filter is set.
    pub disc_next: Vec<f32>,
    /// 1 for the last transition of a skill or episode: the SAC target never bootstraps
    /// past it.
    pub done: Vec<f32>,
    /// Transitions left in the current skill, this one included (1 where `done`). With
    /// `gamma = 1` the critic's target, the reward left in the skill, depends on it.
    pub steps_left: Vec<f32>,
    /// Which policy version produced this batch.
    pub policy_version: u64,
}

/// The fields of a batch in their wire order, each with its width.
type Fields<'a> = [(&'a [f32], usize); 8];

/// The names of [`TransitionBatch::fields`], in the same order (checkpoints use them).
pub const FIELD_NAMES: [&str; 8] = [
    "obs",
    "skill",
    "action",
    "next_obs",
    "disc_obs",
    "disc_next",
    "done",
    "steps_left",
];

impl TransitionBatch {
    pub fn new(obs_dim: usize, skill_dim: usize, action_dim: usize, disc_dim: usize) -> Self {
        Self {
            obs_dim,
            skill_dim,
            action_dim,
            disc_dim,
            ..Default::default()
        }
    }

    /// An empty batch of the same widths.
    pub fn empty_like(&self) -> Self {
        Self::new(self.obs_dim, self.skill_dim, self.action_dim, self.disc_dim)
    }

    pub fn len(&self) -> usize {
        self.done.len()
    }

    pub fn is_empty(&self) -> bool {
        self.done.is_empty()
    }

    /// The widths of the fields, in [`Self::fields`]'s order.
    pub fn widths(&self) -> [usize; 8] {
        let (o, z, a, d) = (self.obs_dim, self.skill_dim, self.action_dim, self.disc_dim);
        [o, z, a, o, d, d, 1, 1]
    }

    /// The fields in their wire order: `obs | skill | action | next_obs | disc_obs |
    /// disc_next | done | steps_left`, each with its width.
    pub fn fields(&self) -> Fields<'_> {
        let w = self.widths();
        [
            (&self.obs, w[0]),
            (&self.skill, w[1]),
            (&self.action, w[2]),
            (&self.next_obs, w[3]),
            (&self.disc_obs, w[4]),
            (&self.disc_next, w[5]),
            (&self.done, w[6]),
            (&self.steps_left, w[7]),
        ]
    }

    fn fields_mut(&mut self) -> [&mut Vec<f32>; 8] {
        [
            &mut self.obs,
            &mut self.skill,
            &mut self.action,
            &mut self.next_obs,
            &mut self.disc_obs,
            &mut self.disc_next,
            &mut self.done,
            &mut self.steps_left,
        ]
    }

    /// The values of every field one after another, as the wire carries them.
    pub fn values(&self) -> impl Iterator<Item = f32> + '_ {
        self.fields()
            .into_iter()
            .flat_map(|(v, _)| v.iter().copied())
    }

    /// A batch of `count` transitions from [`Self::values`] (which must hold exactly as many
    /// values as the widths ask for).
    pub fn from_values(
        widths: (usize, usize, usize, usize),
        count: usize,
        values: &[f32],
        policy_version: u64,
    ) -> Self {
        let mut batch = Self::new(widths.0, widths.1, widths.2, widths.3);
        batch.policy_version = policy_version;
        let sizes = batch.widths().map(|w| w * count);
        let mut rest = values;
        for (field, size) in batch.fields_mut().into_iter().zip(sizes) {
            let (head, tail) = rest.split_at(size.min(rest.len()));
            field.extend_from_slice(head);
            rest = tail;
        }
        batch
    }

    /// Append one transition; it ends its skill (`done`) when `steps_left` is 1.
    pub fn push(
        &mut self,
        obs: &[f32],
        skill: &[f32],
        action: &[f32],
        next_obs: &[f32],
        [disc_obs, disc_next]: [&[f32]; 2],
        steps_left: usize,
    ) {
        self.obs.extend_from_slice(obs);
        self.skill.extend_from_slice(skill);
        self.action.extend_from_slice(action);
        self.next_obs.extend_from_slice(next_obs);
        self.disc_obs.extend_from_slice(disc_obs);
        self.disc_next.extend_from_slice(disc_next);
        self.done.push(if steps_left <= 1 { 1.0 } else { 0.0 });
        self.steps_left.push(steps_left as f32);
    }

    /// Append row `i` of `other`.
    pub fn push_row(&mut self, other: &TransitionBatch, i: usize) {
        for (field, (values, w)) in self.fields_mut().into_iter().zip(other.fields()) {
            field.extend_from_slice(&values[i * w..(i + 1) * w]);
        }
    }

    /// Overwrite row `i` with row `j` of `other`.
    pub fn set_row(&mut self, i: usize, other: &TransitionBatch, j: usize) {
        for (field, (values, w)) in self.fields_mut().into_iter().zip(other.fields()) {
            field[i * w..(i + 1) * w].copy_from_slice(&values[j * w..(j + 1) * w]);
        }
    }

    /// Append all of `other`; the result's policy version is the older of the two (the lag
    /// that counts).
    pub fn append(&mut self, other: &TransitionBatch) {
        self.policy_version = if self.is_empty() {
            other.policy_version
        } else {
            self.policy_version.min(other.policy_version)
        };
        for (field, (values, _)) in self.fields_mut().into_iter().zip(other.fields()) {
            field.extend_from_slice(values);
        }
    }

    /// Remove and return the first `n` transitions (all of them if there are fewer).
    pub fn split_off_front(&mut self, n: usize) -> TransitionBatch {
        let n = n.min(self.len());
        let mut front = self.empty_like();
        front.policy_version = self.policy_version;
        let widths = self.widths();
        for ((from, to), w) in self
            .fields_mut()
            .into_iter()
            .zip(front.fields_mut())
            .zip(widths)
        {
            to.extend(from.drain(..n * w));
        }
        front
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(n: usize) -> TransitionBatch {
        let mut b = TransitionBatch::new(2, 1, 1, 1);
        for i in 0..n {
            let v = i as f32;
            b.push(
                &[v, -v],
                &[0.5],
                &[0.1],
                &[v + 1.0, -v],
                [&[v - 1.0], &[v]],
                1 + i % 3,
            );
        }
        b
    }

    #[test]
    fn rows_move_whole_and_values_round_trip() {
        let b = batch(5);
        let back =
            TransitionBatch::from_values((2, 1, 1, 1), 5, &b.values().collect::<Vec<_>>(), 0);
        assert_eq!(back, b);
        let mut rows = b.empty_like();
        for i in [4, 0] {
            rows.push_row(&b, i);
        }
        assert_eq!(
            (rows.obs.as_slice(), rows.done.as_slice()),
            ([4.0, -4.0, 0.0, -0.0].as_slice(), [0.0, 1.0].as_slice())
        );
        rows.set_row(1, &b, 2);
        assert_eq!(rows.next_obs, vec![5.0, -4.0, 3.0, -2.0]);
        let mut all = b.clone();
        let front = all.split_off_front(2);
        assert_eq!((front.len(), all.len(), all.obs[0]), (2, 3, 2.0));
        let mut joined = front;
        joined.append(&all);
        assert_eq!(joined, b);
    }
}
