//! Embedding tog: build a framework once, prepare a scene (with depth),
//! ask two questions, print each answer's grasp and robot pose. Run:
//! cargo run -p tog-engine --example embed -- examples/demo/scene.png examples/demo/kb examples/demo/segments [DEPTH.png]
//!
//! Without a depth PNG the example makes one: a flat table 0.6 m from the
//! camera (a stand-in, so the pose part runs on the committed demo).
use tog_engine::framework::{Framework, FrameworkConfig, RecognizerSpec, SegmenterSpec};
use tog_engine::kb::{KbSource, KnowledgeBase};
use tog_engine::pose::Intrinsics;
use tog_engine::service::{
    DepthSource, ImageSource, Question, SceneInput, SegmentsSource, Session,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (image, kb, masks, depth) = match &args[..] {
        [i, k, m] => (i, k, m, None),
        [i, k, m, d] => (i, k, m, Some(d)),
        _ => return Err("usage: embed SCENE.png KB_DIR MASKS_DIR [DEPTH.png]".into()),
    };
    // Binary-TOG with two stages overridden: given masks, no-network recognition.
    let config = FrameworkConfig {
        segmenter: SegmenterSpec::Given,
        recognizer: RecognizerSpec::MeanColour,
        ..FrameworkConfig::default()
    };
    let kb = KnowledgeBase::open(&KbSource::Dir(kb.into()))?;
    let session = Session::new(Framework::new(
        &config,
        kb,
        &tog_weights::Resolver::new(None),
    )?);
    let intrinsics = Intrinsics {
        fx: 600.0,
        fy: 600.0,
        ppx: 128.0,
        ppy: 128.0,
    };
    let depth = match depth {
        Some(d) => ImageSource::Path(d.into()),
        None => {
            let (w, h) = image::image_dimensions(image)?;
            let table = image::ImageBuffer::from_pixel(w, h, image::Luma([600u16]));
            let mut png = std::io::Cursor::new(Vec::new());
            image::DynamicImage::ImageLuma16(table).write_to(&mut png, image::ImageFormat::Png)?;
            ImageSource::Bytes(png.into_inner())
        }
    };
    let input = SceneInput::new(ImageSource::Path(image.into()))
        .with_segments(SegmentsSource::Path(masks.into()))
        .with_depth(DepthSource::new(depth, intrinsics));
    let scene = session.prepare(input)?;
    for task in ["handover", "hitting"] {
        let answer = session.ask(&scene, &Question::new("hammer_01", task))?;
        println!(
            "{task}: {:?} ({:.3} s)",
            answer.record.grasp, answer.record.timings.query_s
        );
        match (&answer.pose, &answer.pose_error) {
            (Some(p), _) => println!(
                "  camera-frame position {:?} m, jaw {:.3} m",
                p.camera.position_m, p.width_m
            ),
            (None, e) => println!("  no pose: {}", e.as_deref().unwrap_or("no depth")),
        }
    }
    Ok(())
}
