//! State normalisation (thesis section 5.2.4): the policy and the discriminator see
//! `x = s - s0`, where `s0` is the state the current skill started in, so a skill means the
//! same displacement from wherever it starts.

/// `obs - s0` with state normalisation, `obs` itself without.
pub fn normalise(obs: &[f32], s0: &[f32], state_norm: bool) -> Vec<f32> {
    if state_norm {
        obs.iter().zip(s0).map(|(s, s0)| s - s0).collect()
    } else {
        obs.to_vec()
    }
}
