//! Stage overlays: five PNGs, written atomically, drawing what the trace holds.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use image::{Rgb, RgbImage};
use tog_engine::types::{Grasp, Segment, Trace};
use tog_engine::viz::{render, write_overlays};
use tog_kernels::BitMask;

fn rect(x0: usize, y0: usize, x1: usize, y1: usize) -> BitMask {
    BitMask::from_fn(80, 60, |x, y| x >= x0 && x < x1 && y >= y0 && y < y1)
}

fn trace() -> Trace {
    let mut t = Trace::new(80, 60, "obj", "transport");
    t.segments_raw = vec![
        Segment::new(rect(10, 10, 40, 30), 1.0, "t"),
        Segment::new(rect(50, 5, 55, 9), 1.0, "t"),
    ];
    t.kept = vec![0];
    t.object_mask = Some(rect(10, 10, 40, 30));
    t.task_region = Some(rect(10, 10, 25, 30));
    t.candidates = vec![Grasp {
        cx: 20.0,
        cy: 20.0,
        w: 20.0,
        h: 8.0,
        theta_rad: 0.0,
        score: 0.9,
    }];
    t.in_region = vec![0];
    t.grasp = Some(t.candidates[0]);
    t
}

#[test]
fn overlays_show_each_stage() {
    let img = RgbImage::from_pixel(80, 60, Rgb([40, 40, 40]));
    let out = render(&img, &trace()).unwrap();
    let names: Vec<&str> = out.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "01_segments.png",
            "02_object.png",
            "03_task_region.png",
            "04_candidates.png",
            "05_grasp.png"
        ]
    );
    let px = |i: usize, x: u32, y: u32| out[i].1.get_pixel(x, y).0;
    // Kept segment tinted, background untouched, dropped segment outlined grey.
    assert_ne!(px(0, 15, 15), [40, 40, 40]);
    assert_eq!(px(0, 45, 45), [40, 40, 40]);
    assert_eq!(px(0, 50, 5), [128, 128, 128]);
    // Object greenish; region magenta-ish only on the region.
    let o = px(1, 20, 20);
    assert!(o[1] > o[0] && o[1] > o[2], "{o:?}");
    let r = px(2, 15, 20);
    assert!(r[0] > 100 && r[2] > 100 && r[1] < 60, "{r:?}");
    assert_eq!(
        px(2, 35, 20)[0],
        px(2, 35, 20)[2],
        "outside the region: no magenta"
    );
    // Final grasp: jaws at x = 20 ± 10 drawn red; closing sides blue.
    assert_eq!(px(4, 30, 20), [255, 0, 0]);
    assert_eq!(px(4, 10, 20), [255, 0, 0]);
    assert_eq!(px(4, 20, 16), [0, 90, 255]);
    // Candidates in the region drawn yellow.
    assert_eq!(px(3, 30, 20), [255, 230, 0]);
}

#[test]
fn overlays_are_written_atomically_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    let sub = dir.path().join("viz");
    let img = RgbImage::from_pixel(80, 60, Rgb([40, 40, 40]));
    let paths = write_overlays(&sub, &img, &trace()).unwrap();
    assert_eq!(paths.len(), 5);
    for p in &paths {
        let back = image::open(p).unwrap().to_rgb8();
        assert_eq!(back.dimensions(), (80, 60));
    }
    let files: Vec<String> = std::fs::read_dir(&sub)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(files.len(), 5, "no temporary files left: {files:?}");
    // A trace for another image size is refused and nothing is written.
    let other = tempfile::tempdir().unwrap();
    let small = RgbImage::new(10, 10);
    assert!(write_overlays(other.path(), &small, &trace()).is_err());
    assert_eq!(std::fs::read_dir(other.path()).unwrap().count(), 0);
    // An empty trace still renders five plain images.
    let empty = Trace::new(80, 60, "o", "t");
    assert!(render(&img, &empty).unwrap().iter().all(|(_, i)| i == &img));
}

#[test]
fn huge_or_non_finite_grasps_are_clipped_not_drawn_forever() {
    let img = RgbImage::from_pixel(80, 60, Rgb([40, 40, 40]));
    let mut t = trace();
    t.candidates = vec![
        Grasp {
            cx: 1e15,
            cy: -1e15,
            w: 1e16,
            h: 1e15,
            theta_rad: 0.3,
            score: 1.0,
        },
        Grasp {
            cx: f64::NAN,
            cy: 0.0,
            w: 5.0,
            h: 5.0,
            theta_rad: 0.0,
            score: 1.0,
        },
        // A line crossing the whole image from far outside.
        Grasp {
            cx: 40.0,
            cy: 30.0,
            w: 1e12,
            h: 2.0,
            theta_rad: 0.0,
            score: 1.0,
        },
    ];
    t.in_region = vec![];
    let start = std::time::Instant::now();
    let out = render(&img, &t).unwrap();
    assert!(start.elapsed().as_secs() < 5);
    // The long horizontal grasp's sides at y = 29 and 31 cross the whole image.
    assert_eq!(out[3].1.get_pixel(0, 29).0, [110, 110, 110]);
    assert_eq!(out[3].1.get_pixel(79, 31).0, [110, 110, 110]);
}
