//! A maze layout as `env.layout_text` carries it. What parses must describe a maze the
//! environment can use: the start cell inside the grid, every wall axis-aligned on the grid.
#![no_main]

use libfuzzer_sys::fuzz_target;
use strata_core::env::MazeLayout;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(layout) = MazeLayout::parse("fuzz", text) else {
        return;
    };
    assert!(layout.rows >= 1 && layout.cols >= 1);
    assert!(layout.start.0 < layout.rows && layout.start.1 < layout.cols);
    let (rows, cols) = (layout.rows as f32, layout.cols as f32);
    for w in &layout.walls {
        assert!(w.x0 == w.x1 || w.y0 == w.y1, "{w:?} is not axis-aligned");
        for (x, y) in [(w.x0, w.y0), (w.x1, w.y1)] {
            assert!(
                (0.0..=cols).contains(&x) && (0.0..=rows).contains(&y),
                "{w:?}"
            );
        }
    }
});
