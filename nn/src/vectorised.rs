//! Element-wise loops compiled for the widest vectors the CPU has. The build targets the
//! x86-64 baseline (SSE2: 4 lanes); [`vectorised!`] compiles a loop again with AVX-512 (16
//! lanes) and AVX2 (8) enabled and picks one at run time, once per call (a cached check).
//! Every version does the same f32 operations in the same order (Rust never fuses `a * b + c`
//! into one rounding), so the results do not depend on the CPU.

/// `vectorised! { fn name(args) { body } }`: `name` runs `body` compiled for AVX-512, AVX2
/// or the baseline, whichever is the widest this CPU runs.
#[macro_export]
macro_rules! vectorised {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block
    ) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) $(-> $ret)? {
                    body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F, checked on the line above.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2, checked on the line above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            body($($arg),*)
        }
    };
}

#[cfg(test)]
mod tests {
    vectorised! {
        fn scale_and_add(dst: &mut [f32], src: &[f32], c: f32) {
            for (d, &s) in dst.iter_mut().zip(src) {
                *d = *d * c + s;
            }
        }
    }

    #[test]
    fn the_vectorised_loop_gives_the_baseline_bits() {
        let src: Vec<f32> = (0..1003).map(|i| (i as f32 * 0.37).sin()).collect();
        let mut dst: Vec<f32> = (0..1003).map(|i| (i as f32 * 1.3).cos()).collect();
        let expected: Vec<u32> = dst
            .iter()
            .zip(&src)
            .map(|(d, s)| (d * 0.71 + s).to_bits())
            .collect();
        scale_and_add(&mut dst, &src, 0.71);
        assert_eq!(
            dst.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            expected
        );
    }
}
