//! Embedding tog: build a framework once, prepare a scene, ask two questions. Run:
//! cargo run -p tog-engine --example embed -- examples/demo/scene.png examples/demo/kb examples/demo/segments
use tog_engine::framework::{Framework, FrameworkConfig, RecognizerSpec, SegmenterSpec};
use tog_engine::kb::{KbSource, KnowledgeBase};
use tog_kernels::BitMask;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [image, kb, masks] = &args[..] else {
        return Err("usage: embed SCENE.png KB_DIR MASKS_DIR".into());
    };
    // Binary-TOG with two stages overridden: given masks, no-network recognition.
    let config = FrameworkConfig {
        segmenter: SegmenterSpec::Given,
        recognizer: RecognizerSpec::MeanColour,
        ..FrameworkConfig::default()
    };
    let kb = KnowledgeBase::open(&KbSource::Dir(kb.into()))?;
    let tog = Framework::new(&config, kb, &tog_weights::Resolver::new(None))?;
    let image = tog_engine::imageio::open_image(image.as_ref())?.to_rgb8();
    let mut files: Vec<_> = std::fs::read_dir(masks)?.collect::<Result<_, _>>()?;
    files.sort_by_key(|e| e.path());
    let masks = files.iter().map(|e| {
        Ok(BitMask::from_gray(
            &tog_engine::imageio::open_image(&e.path())?.to_luma8(),
        ))
    });
    let scene = tog.prepare_with_masks(image, masks.collect::<Result<_, image::ImageError>>()?)?;
    for task in ["handover", "hitting"] {
        let trace = tog.query(&scene, "hammer_01", task)?;
        println!("{task}: {:?} ({:.3} s)", trace.grasp, trace.timings.query_s);
    }
    Ok(())
}
