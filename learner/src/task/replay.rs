//! The task learner's replay: a FIFO ring of `(obs, action, reward, obs', terminal)` rows
//! and, with `train.her = "future"`, what hindsight relabelling needs of each row (what it
//! achieved, where its episode ends) to show a sampled row for a goal achieved later in its
//! episode, with its reward and terminal recomputed for that goal (SB3's `HerReplayBuffer`).

use crate::sac::SacBatch;
use crate::snapshot::{Checkpointable, Snapshot, SnapshotError};
use candle_core::{Device, Tensor};
use strata_actor::task::GoalRelabel;
use strata_core::Rng;
use strata_core::task::{Her, TaskConfig};

/// A FIFO ring of `(obs, action, reward, obs', terminal)` rows.
pub(super) struct TaskReplay {
    capacity: usize,
    obs_dim: usize,
    action_dim: usize,
    head: usize,
    len: usize,
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    pub(super) terminal: Vec<f32>,
    pub(super) her: Option<Hindsight>,
}

/// What hindsight relabelling (`train.her = "future"`) keeps of each row.
pub(super) struct Hindsight {
    relabel: GoalRelabel,
    /// A sampled row is relabelled with probability `goals / (goals + 1)`.
    goals: usize,
    /// The achieved goal where the transition starts and where it ends.
    achieved: Vec<f32>,
    achieved_next: Vec<f32>,
    /// Base steps a decision takes at most: 1 flat, a manager's skill length above. Above
    /// 1, `path` keeps the achieved goal after each base step of a row (room for `steps`,
    /// the row's own `path_len` of them first), so that a relabelled decision earns what
    /// its base steps would have toward the new goal.
    steps: usize,
    path: Vec<f32>,
    path_len: Vec<f32>,
    /// The return ended at a time limit (`train.bootstrap_time_limit = false`), whatever
    /// the goal.
    time_end: Vec<f32>,
    /// The row of the last transition of each row's episode (`OPEN` while it runs).
    end: Vec<u32>,
    /// The rows of the episode in progress.
    open: Vec<u32>,
}

/// An episode still running: its rows' future ends at the newest row.
const OPEN: u32 = u32::MAX;

/// Row `i` of a column as wide as `values`: appended while the ring fills, overwritten after.
fn put(column: &mut Vec<f32>, i: usize, values: &[f32]) {
    let w = values.len();
    if column.len() <= i * w {
        column.extend_from_slice(values);
    } else {
        column[i * w..(i + 1) * w].copy_from_slice(values);
    }
}

/// One transition and, for hindsight, what it achieved.
pub(super) struct Row<'a> {
    pub(super) obs: &'a [f32],
    pub(super) action: &'a [f32],
    pub(super) reward: f32,
    pub(super) next_obs: &'a [f32],
    pub(super) terminal: bool,
    pub(super) achieved: &'a [f32],
    /// The achieved goal after each base step of the decision (the last: where it ends).
    pub(super) path: &'a [f32],
    pub(super) time_end: bool,
}

impl TaskReplay {
    pub(super) fn new(
        capacity: usize,
        obs_dim: usize,
        action_dim: usize,
        her: Option<Hindsight>,
    ) -> Self {
        Self {
            capacity,
            obs_dim,
            action_dim,
            head: 0,
            len: 0,
            obs: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            next_obs: Vec::new(),
            terminal: Vec::new(),
            her,
        }
    }

    pub(super) fn push(&mut self, row: Row) {
        let i = if self.len < self.capacity {
            self.len += 1;
            self.len - 1
        } else {
            let i = self.head;
            self.head = (self.head + 1) % self.capacity;
            i
        };
        put(&mut self.obs, i, row.obs);
        put(&mut self.action, i, row.action);
        put(&mut self.reward, i, &[row.reward]);
        put(&mut self.next_obs, i, row.next_obs);
        put(&mut self.terminal, i, &[f32::from(u8::from(row.terminal))]);
        if let Some(h) = &mut self.her {
            let g = h.relabel.goal_dim();
            let end = &row.path[row.path.len().saturating_sub(g)..];
            put(&mut h.achieved, i, row.achieved);
            put(&mut h.achieved_next, i, end);
            if h.steps > 1 {
                // Fixed-width rows: `path_len` says how much of one is the row's.
                let mut path = row.path.to_vec();
                path.resize(h.steps * g, 0.0);
                put(&mut h.path, i, &path);
                put(&mut h.path_len, i, &[(row.path.len() / g) as f32]);
            }
            put(&mut h.time_end, i, &[f32::from(u8::from(row.time_end))]);
            if h.end.len() <= i {
                h.end.push(OPEN);
            } else {
                h.end[i] = OPEN;
            }
            h.open.push(i as u32);
        }
    }

    /// The episode in progress ended: its rows' future is complete.
    pub(super) fn end_episode(&mut self) {
        if let Some(h) = &mut self.her
            && let Some(&last) = h.open.last()
        {
            for &r in &h.open {
                h.end[r as usize] = last;
            }
            h.open.clear();
        }
    }

    /// `n` rows drawn uniformly with replacement, with the actor's noise, as a SAC batch;
    /// with hindsight, some of them for a goal achieved later in their episode.
    pub(super) fn sample(&self, n: usize, rng: &mut Rng) -> SacBatch {
        let (o, a) = (self.obs_dim, self.action_dim);
        let mut b = SacBatch {
            rows: n,
            input: Vec::with_capacity(n * o),
            critic_input: Vec::new(),
            action: Vec::with_capacity(n * a),
            reward: Vec::with_capacity(n),
            next_input: Vec::with_capacity(n * o),
            next_critic_input: Vec::new(),
            done: Vec::with_capacity(n),
            noise: Vec::new(),
            next_noise: Vec::new(),
        };
        for _ in 0..n {
            let i = rng.below(self.len);
            b.input.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            b.action.extend_from_slice(&self.action[i * a..(i + 1) * a]);
            b.next_input
                .extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            let (reward, done) = match &self.her {
                Some(h) if rng.below(h.goals + 1) != 0 => {
                    let goal = self.future_goal(h, i, rng);
                    let g = h.relabel.goal_dim();
                    let (at, at_next) = (
                        &h.achieved[i * g..(i + 1) * g],
                        &h.achieved_next[i * g..(i + 1) * g],
                    );
                    let rows = b.input.len() - o;
                    h.relabel.set_goal(&mut b.input[rows..], at, goal);
                    h.relabel.set_goal(&mut b.next_input[rows..], at_next, goal);
                    let (reward, terminal) = h.relabel.decision_reward(h.path_of(i), goal);
                    (reward, f32::from(u8::from(terminal || h.time_end[i] > 0.0)))
                }
                _ => (self.reward[i], self.terminal[i]),
            };
            b.reward.push(reward);
            b.done.push(done);
        }
        // The critics see what the actor sees: no skill clock in a task.
        b.critic_input = b.input.clone();
        b.next_critic_input = b.next_input.clone();
        b.noise = rng.normals(n * a);
        b.next_noise = rng.normals(n * a);
        b
    }

    /// The goal achieved at the end of a row drawn uniformly from row `i` to the last of
    /// its episode (the newest row while the episode runs).
    fn future_goal<'a>(&self, h: &'a Hindsight, i: usize, rng: &mut Rng) -> &'a [f32] {
        let newest = if self.len < self.capacity {
            self.len - 1
        } else {
            (self.head + self.capacity - 1) % self.capacity
        };
        let end = match h.end[i] {
            OPEN => newest,
            e => e as usize,
        };
        let span = (end + self.capacity - i) % self.capacity + 1;
        let j = (i + rng.below(span)) % self.capacity;
        let g = h.relabel.goal_dim();
        &h.achieved_next[j * g..(j + 1) * g]
    }

    fn columns(&mut self) -> Vec<(&'static str, &mut Vec<f32>, usize)> {
        let (o, a) = (self.obs_dim, self.action_dim);
        let mut columns = vec![
            ("obs", &mut self.obs, o),
            ("action", &mut self.action, a),
            ("reward", &mut self.reward, 1),
            ("next_obs", &mut self.next_obs, o),
            ("terminal", &mut self.terminal, 1),
        ];
        if let Some(h) = &mut self.her {
            let g = h.relabel.goal_dim();
            columns.extend([
                ("achieved", &mut h.achieved, g),
                ("achieved_next", &mut h.achieved_next, g),
                ("time_end", &mut h.time_end, 1),
            ]);
            if h.steps > 1 {
                columns.extend([
                    ("path", &mut h.path, h.steps * g),
                    ("path_len", &mut h.path_len, 1),
                ]);
            }
        }
        columns
    }
}

impl Checkpointable for TaskReplay {
    fn save(&self, snap: &mut Snapshot) -> Result<(), SnapshotError> {
        snap.put("task_replay/len", &self.len)?;
        snap.put("task_replay/head", &self.head)?;
        if self.len == 0 {
            return Ok(());
        }
        let (o, a, n) = (self.obs_dim, self.action_dim, self.len);
        let mut columns = vec![
            ("obs", &self.obs, o),
            ("action", &self.action, a),
            ("reward", &self.reward, 1),
            ("next_obs", &self.next_obs, o),
            ("terminal", &self.terminal, 1),
        ];
        if let Some(h) = &self.her {
            let g = h.relabel.goal_dim();
            columns.extend([
                ("achieved", &h.achieved, g),
                ("achieved_next", &h.achieved_next, g),
                ("time_end", &h.time_end, 1),
            ]);
            if h.steps > 1 {
                columns.extend([("path", &h.path, h.steps * g), ("path_len", &h.path_len, 1)]);
            }
            let end = Tensor::from_slice(&h.end, n, &Device::Cpu)?;
            snap.put_tensor("task_replay/end", &end)?;
            snap.put("task_replay/open", &h.open)?;
        }
        for (name, v, w) in columns {
            let t = Tensor::from_slice(v, (n, w), &Device::Cpu)?;
            snap.put_tensor(format!("task_replay/{name}"), &t)?;
        }
        Ok(())
    }

    fn restore(&mut self, snap: &Snapshot) -> Result<(), SnapshotError> {
        let n: usize = snap.get("task_replay/len")?;
        let head: usize = snap.get("task_replay/head")?;
        if n > self.capacity || head >= self.capacity.max(1) {
            return Err(SnapshotError::Mismatch {
                name: "task_replay".into(),
                message: format!(
                    "{n} transitions (head {head}) do not fit sac.buffer_size {}",
                    self.capacity
                ),
            });
        }
        (self.len, self.head) = (n, head);
        for (name, v, w) in self.columns() {
            v.clear();
            if n == 0 {
                continue;
            }
            let name = format!("task_replay/{name}");
            let t = snap.tensor(&name)?;
            if t.dims() != [n, w] {
                return Err(SnapshotError::Mismatch {
                    name,
                    message: format!("shape {:?}, expected [{n}, {w}]", t.dims()),
                });
            }
            *v = t.flatten_all()?.to_vec1()?;
        }
        if let Some(h) = &mut self.her {
            h.end.clear();
            h.open = if n == 0 {
                Vec::new()
            } else {
                let end = snap.tensor("task_replay/end")?;
                if end.dims() != [n] {
                    return Err(SnapshotError::Mismatch {
                        name: "task_replay/end".into(),
                        message: format!("shape {:?}, expected [{n}]", end.dims()),
                    });
                }
                h.end = end.to_vec1()?;
                snap.get("task_replay/open")?
            };
        }
        Ok(())
    }
}

impl Hindsight {
    /// The achieved goal after each base step of row `i`.
    fn path_of(&self, i: usize) -> &[f32] {
        let g = self.relabel.goal_dim();
        if self.steps == 1 {
            return &self.achieved_next[i * g..(i + 1) * g];
        }
        let at = i * self.steps * g;
        &self.path[at..at + self.path_len[i] as usize * g]
    }
}

/// The replay's hindsight relabelling, where `train.her` asks for it, for decisions of at
/// most `steps` base steps.
pub(super) fn hindsight(config: &TaskConfig, steps: usize) -> Option<Hindsight> {
    if config.train.her != Her::Future {
        return None;
    }
    Some(Hindsight {
        relabel: GoalRelabel::of(config)?,
        goals: config.train.her_goals,
        achieved: Vec::new(),
        achieved_next: Vec::new(),
        steps: steps.max(1),
        path: Vec::new(),
        path_len: Vec::new(),
        time_end: Vec::new(),
        end: Vec::new(),
        open: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A replay of 5 rows on a nav goal task (observation: position, then the goal) with
    /// hindsight, holding episode A (3 rows, finished), then B (2 rows, finished), then C
    /// (2 rows, running) over A's first two. Each row's action is its id, its stored
    /// reward 0.5 (no sparse reward is), its goal (9, 9), and row k of an episode achieves
    /// (base + k + 1, 0) from (base + k, 0).
    fn hindsight_replay() -> (TaskReplay, Vec<Vec<f32>>) {
        let config = TaskConfig::from_toml(
            "[task]\ngoal = [9.0, 9.0]\nradius = 0.1\n[train]\nher = \"future\"\n",
            &[],
        )
        .unwrap();
        let mut replay = TaskReplay::new(5, 4, 1, hindsight(&config, 1));
        let mut achieved_next = vec![Vec::new(); 7];
        let mut id = 0;
        for (base, rows, ends) in [(0.0, 3, true), (10.0, 2, true), (20.0, 2, false)] {
            for k in 0..rows {
                let (at, next) = ([base + k as f32, 0.0], [base + k as f32 + 1.0, 0.0]);
                replay.push(Row {
                    obs: &[at[0], at[1], 9.0, 9.0],
                    action: &[id as f32],
                    reward: 0.5,
                    next_obs: &[next[0], next[1], 9.0, 9.0],
                    terminal: false,
                    achieved: &at,
                    path: &next,
                    time_end: false,
                });
                achieved_next[id] = next.to_vec();
                id += 1;
            }
            if ends {
                replay.end_episode();
            }
        }
        (replay, achieved_next)
    }

    #[test]
    fn hindsight_relabels_with_goals_achieved_later_in_the_same_episode_and_recomputes_rewards() {
        let (replay, achieved_next) = hindsight_replay();
        // Ids 0 and 1 (A's first rows) were overwritten by C's: the ring holds ids 5, 6, 2,
        // 3, 4 in rows 0 to 4. The future of each id, by id.
        let future: [&[usize]; 7] = [&[], &[], &[2], &[3, 4], &[4], &[5, 6], &[6]];
        let mut rng = Rng::new(7);
        let b = replay.sample(4000, &mut rng);
        let (mut relabelled, mut own_goal) = (0, 0);
        for r in 0..b.rows {
            let id = b.action[r] as usize;
            let (input, next) = (&b.input[4 * r..4 * r + 4], &b.next_input[4 * r..4 * r + 4]);
            assert_eq!(input[2..], next[2..], "one goal for both ends");
            if input[2..] == [9.0, 9.0] {
                assert_eq!((b.reward[r], b.done[r]), (0.5, 0.0), "the row as stored");
                continue;
            }
            relabelled += 1;
            let goal = input[2..].to_vec();
            assert!(
                future[id].iter().any(|&j| achieved_next[j] == goal),
                "id {id} relabelled with {goal:?}, not from its episode's future"
            );
            // Recomputed for the new goal: 1 and a terminal on reaching it, 0 otherwise;
            // never the stored 0.5.
            let reached = goal == achieved_next[id];
            own_goal += usize::from(reached);
            assert_eq!(
                (b.reward[r], b.done[r]),
                if reached { (1.0, 1.0) } else { (0.0, 0.0) },
                "id {id} for {goal:?}"
            );
        }
        let share = relabelled as f64 / b.rows as f64;
        assert!((0.77..0.83).contains(&share), "4 of 5 relabelled: {share}");
        assert!(
            own_goal > 0 && own_goal < relabelled,
            "{own_goal} of {relabelled}"
        );
    }

    /// A manager's decisions of up to 3 base steps on a dense nav goal task: row 0 goes
    /// (0, 0) -> (1, 0) -> (2, 0) -> (3, 0), row 1 (3, 0) -> (4, 0) -> (5, 0) (the episode
    /// ended after 2 of its base steps). Relabelled, each earns what its base steps would
    /// have: `-distance` after each, up to the first within the radius, which ends it.
    #[test]
    fn hindsight_pays_a_relabelled_decision_what_each_of_its_base_steps_would_have() {
        let config = TaskConfig::from_toml(
            "[task]\ngoal = [9.0, 9.0]\nradius = 0.1\nreward = \"dense\"\n\
             [train]\nher = \"future\"\nher_goals = 1000\n",
            &[],
        )
        .unwrap();
        let mut replay = TaskReplay::new(4, 4, 1, hindsight(&config, 3));
        let paths: [&[f32]; 2] = [&[1.0, 0.0, 2.0, 0.0, 3.0, 0.0], &[4.0, 0.0, 5.0, 0.0]];
        for (id, (from, path)) in [[0.0, 0.0], [3.0, 0.0]].iter().zip(paths).enumerate() {
            let end = &path[path.len() - 2..];
            replay.push(Row {
                obs: &[from[0], from[1], 9.0, 9.0],
                action: &[id as f32],
                reward: 0.5,
                next_obs: &[end[0], end[1], 9.0, 9.0],
                terminal: false,
                achieved: from,
                path,
                time_end: false,
            });
        }
        replay.end_episode();
        // By hand: (row, goal) -> (reward, done).
        let by_hand = |id: usize, goal: &[f32]| match (id, goal) {
            (0, [3.0, 0.0]) => (-3.0, 1.0), // -2 - 1 - 0, arriving at the third base step
            (0, [5.0, 0.0]) => (-9.0, 0.0), // -4 - 3 - 2
            (1, [5.0, 0.0]) => (-1.0, 1.0), // -1 - 0
            other => panic!("{other:?} is not from the row's future"),
        };
        let b = replay.sample(2000, &mut Rng::new(5));
        let mut seen = std::collections::BTreeSet::new();
        for r in 0..b.rows {
            let (id, goal) = (b.action[r] as usize, &b.input[4 * r + 2..4 * r + 4]);
            if goal == [9.0, 9.0] {
                continue;
            }
            assert_eq!(
                (b.reward[r], b.done[r]),
                by_hand(id, goal),
                "row {id}, {goal:?}"
            );
            seen.insert((id, goal[0] as i32));
        }
        assert_eq!(seen.len(), 3, "every (row, future goal) drawn: {seen:?}");
        // A checkpoint keeps the paths.
        let mut snap = Snapshot::default();
        replay.save(&mut snap).unwrap();
        let mut back = TaskReplay::new(4, 4, 1, hindsight(&config, 3));
        back.restore(&snap).unwrap();
        let again = back.sample(2000, &mut Rng::new(5));
        assert_eq!(
            (b.input, b.reward, b.done),
            (again.input, again.reward, again.done)
        );
    }

    #[test]
    fn hindsight_survives_a_checkpoint() {
        let (replay, _) = hindsight_replay();
        let mut snap = Snapshot::default();
        replay.save(&mut snap).unwrap();
        let (mut back, _) = hindsight_replay();
        back.her.as_mut().unwrap().end.clear();
        back.restore(&snap).unwrap();
        let (a, b) = (
            replay.sample(64, &mut Rng::new(3)),
            back.sample(64, &mut Rng::new(3)),
        );
        assert_eq!((a.input, a.reward, a.done), (b.input, b.reward, b.done));
        let (h, g) = (replay.her.as_ref().unwrap(), back.her.as_ref().unwrap());
        assert_eq!((&h.end, &h.open), (&g.end, &g.open));
    }
}
