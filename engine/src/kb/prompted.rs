//! Reference masks from a few clicks: SAM's predictor turns points and boxes
//! on a reference image into the object mask and the affordance masks of a
//! new knowledge-base entry (`tog kb add --object-point …`, and GUI tools).
//!
//! The policy, one rule each:
//! - every prompt is decoded with multimask output and the mask with the
//!   highest predicted IoU is kept (the first on a tie, as numpy's `argmax`);
//!   logits are thresholded as segment-anything's `SamPredictor.predict`
//!   does (set where the logit is greater than the model's `mask_threshold`);
//! - an affordance mask is clipped to the object mask (affordances are parts
//!   of the object, and SAM's masks of small parts often leak onto the
//!   background);
//! - points lie in the image (`0 ≤ x < width`, `0 ≤ y < height`, pixel
//!   coordinates: the point `(x, y)` is on pixel `(⌊x⌋, ⌊y⌋)`); a box
//!   `[x0, y0, x1, y1]` lies in `[0, width] × [0, height]` with `x0 < x1`,
//!   `y0 < y1`;
//! - a prompt has at least one positive point or a box (negative points
//!   alone do not say what to segment);
//! - an affordance's positive points lie on the object mask; its negative
//!   points only in the image (they steer SAM, and clipping removes whatever
//!   lies off the object anyway);
//! - a mask that comes out empty (the object's, or an affordance's after
//!   clipping) is an error.
//!
//! Every violation is an [`EngineError::Input`] that says what to change.
//! Nothing here writes to a knowledge base: the masks go into an
//! [`AddRequest`] as [`MaskSource::Given`] (see [`ReferenceMasks::apply`])
//! and through [`super::add_entry`] — the same validation and atomic write
//! as mask files — or [`super::check_add`] for a dry run.
//!
//! [`PromptSession`] embeds the image once and decodes each prompt on its
//! own (the decoder is cheap next to the encoder), so a GUI can re-run it on
//! every click; [`segment_reference`] is the whole composition the CLI runs.
//! Previews are drawn by [`super::preview`].

use std::path::Path;

use image::RgbImage;
use tog_kernels::BitMask;
use tog_sam::{PointLabel, Prompt, Sam, SamPredictor};

use super::add::{AddRequest, MaskSource};
use super::problem::{is_valid_key, load_mask, Problems};
use crate::error::{EngineError, Result};

/// Name of the stage in errors from the SAM predictor.
pub const PROMPTED_STAGE_NAME: &str = "sam-prompts";

/// What [`MaskSource::Given`] masks from prompts name as their file in problems.
pub const PROMPTS_ORIGIN: &str = "(prompts)";

/// One click on the reference image, in pixel coordinates (x right, y down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Click {
    /// Column coordinate.
    pub x: f64,
    /// Row coordinate.
    pub y: f64,
    /// Foreground (`true`: "this is part of it") or background (`false`: "this is not").
    pub positive: bool,
}

impl Click {
    /// A foreground click.
    pub fn positive(x: f64, y: f64) -> Self {
        Click {
            x,
            y,
            positive: true,
        }
    }

    /// A background click.
    pub fn negative(x: f64, y: f64) -> Self {
        Click {
            x,
            y,
            positive: false,
        }
    }

    /// The pixel the click falls on, if it lies in a `width × height` image.
    pub fn pixel(&self, width: usize, height: usize) -> Option<(usize, usize)> {
        let inside = self.x.is_finite()
            && self.y.is_finite()
            && self.x >= 0.0
            && self.y >= 0.0
            && self.x < width as f64
            && self.y < height as f64;
        inside.then(|| (self.x.floor() as usize, self.y.floor() as usize))
    }
}

/// The prompt of one mask: clicks (in the order SAM receives them) and an
/// optional box `[x0, y0, x1, y1]` in pixels.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ClickPrompt {
    /// The clicks.
    pub clicks: Vec<Click>,
    /// The box.
    pub bbox: Option<[f64; 4]>,
}

impl ClickPrompt {
    /// Whether the prompt has no click and no box.
    pub fn is_empty(&self) -> bool {
        self.clicks.is_empty() && self.bbox.is_none()
    }

    /// The same prompt as tog-sam's [`Prompt`] (original-image coordinates).
    pub fn to_sam(&self) -> Prompt {
        Prompt {
            points: self
                .clicks
                .iter()
                .map(|c| {
                    let label = if c.positive {
                        PointLabel::Foreground
                    } else {
                        PointLabel::Background
                    };
                    ([c.x, c.y], label)
                })
                .collect(),
            bbox: self.bbox,
            mask_input: None,
        }
    }

    /// Checks the prompt against a `width × height` image (see the module
    /// docs); `what` names the mask in the error, e.g. `"the object"`.
    pub fn check(&self, what: &str, width: usize, height: usize) -> Result<()> {
        for c in &self.clicks {
            if c.pixel(width, height).is_none() {
                return Err(EngineError::Input(format!(
                    "{what}: point ({}, {}) lies outside the {width}x{height} image; \
                     points are pixel coordinates with 0 <= x < {width} and 0 <= y < {height}",
                    c.x, c.y
                )));
            }
        }
        if let Some([x0, y0, x1, y1]) = self.bbox {
            let (w, h) = (width as f64, height as f64);
            let ok = [x0, y0, x1, y1].iter().all(|v| v.is_finite())
                && x0 >= 0.0
                && y0 >= 0.0
                && x1 <= w
                && y1 <= h
                && x0 < x1
                && y0 < y1;
            if !ok {
                return Err(EngineError::Input(format!(
                    "{what}: box ({x0}, {y0}, {x1}, {y1}) is not a box inside the {width}x{height} image; \
                     give X0,Y0,X1,Y1 with 0 <= X0 < X1 <= {width} and 0 <= Y0 < Y1 <= {height}"
                )));
            }
        }
        if self.bbox.is_none() && !self.clicks.iter().any(|c| c.positive) {
            return Err(EngineError::Input(format!(
                "{what}: the prompt has no positive point and no box, so nothing says what to \
                 segment; add a positive point on it (or a box around it)"
            )));
        }
        Ok(())
    }
}

/// One mask predicted from a prompt.
#[derive(Debug, Clone, PartialEq)]
pub struct PromptedMask {
    /// The mask kept (for an affordance: clipped to the object mask).
    pub mask: BitMask,
    /// Which of SAM's multimask outputs was kept (highest predicted IoU).
    pub choice: usize,
    /// SAM's predicted IoU of every multimask output, in output order.
    pub predicted_ious: Vec<f32>,
    /// Pixels of the chosen mask before clipping (equal to the mask's area
    /// for an object).
    pub predicted_area: u64,
}

impl PromptedMask {
    /// SAM's predicted IoU of the kept mask.
    pub fn predicted_iou(&self) -> f32 {
        self.predicted_ious.get(self.choice).copied().unwrap_or(0.0)
    }
}

/// A model with one reference image embedded: decode any number of prompts.
#[derive(Debug)]
pub struct PromptSession<'a> {
    predictor: SamPredictor<'a>,
    threshold: f32,
    width: usize,
    height: usize,
}

impl<'a> PromptSession<'a> {
    /// Runs SAM's image encoder on `image` once (the slow part: seconds for
    /// ViT-L on a CPU). Errors: an image SAM cannot take (under 8 pixels a side).
    pub fn new(model: &'a Sam, image: &RgbImage) -> Result<Self> {
        let (width, height) = (image.width() as usize, image.height() as usize);
        let img = tog_sam::RgbImage::new(width, height, image.as_raw().clone())
            .map_err(|e| EngineError::Input(format!("reference image: {e}")))?;
        let mut predictor = SamPredictor::new(model);
        predictor
            .set_image(&img)
            .map_err(|e| EngineError::stage(PROMPTED_STAGE_NAME, e))?;
        Ok(PromptSession {
            predictor,
            threshold: model.config.mask_threshold,
            width,
            height,
        })
    }

    /// The image size as (width, height).
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// SAM's best mask for `prompt` (checked with [`ClickPrompt::check`]),
    /// not clipped and possibly empty; `what` names it in errors.
    pub fn predict(&self, what: &str, prompt: &ClickPrompt) -> Result<PromptedMask> {
        prompt.check(what, self.width, self.height)?;
        let predictions = self
            .predictor
            .predict(&[prompt.to_sam()], true)
            .map_err(|e| EngineError::stage(PROMPTED_STAGE_NAME, e))?;
        let Some(p) = predictions.into_iter().next() else {
            return Err(EngineError::stage(
                PROMPTED_STAGE_NAME,
                "the predictor returned no prediction",
            ));
        };
        let mut choice = None;
        for (i, &iou) in p.iou.iter().enumerate() {
            let better = match choice {
                None => !iou.is_nan(),
                Some(c) => iou > p.iou[c],
            };
            if better {
                choice = Some(i);
            }
        }
        let (Some(choice), Some(logits)) = (choice, choice.and_then(|c| p.logits.get(c))) else {
            return Err(EngineError::stage(
                PROMPTED_STAGE_NAME,
                format!(
                    "no usable mask among the predictor's outputs (predicted IoUs {:?})",
                    p.iou
                ),
            ));
        };
        let (h, w) = p.size;
        if (w, h) != (self.width, self.height) || logits.len() != w * h {
            return Err(EngineError::stage(
                PROMPTED_STAGE_NAME,
                format!(
                    "the predictor returned {w}x{h} logits for a {}x{} image",
                    self.width, self.height
                ),
            ));
        }
        let t = self.threshold;
        let mask = BitMask::from_fn(w, h, |x, y| logits[y * w + x] > t);
        Ok(PromptedMask {
            predicted_area: mask.area(),
            mask,
            choice,
            predicted_ious: p.iou,
        })
    }

    /// The object mask for `prompt`: [`Self::predict`], and an error when it is empty.
    pub fn object_mask(&self, prompt: &ClickPrompt) -> Result<PromptedMask> {
        let m = self.predict("the object", prompt)?;
        if m.mask.is_empty() {
            return Err(EngineError::Input(format!(
                "the object mask predicted from the prompts is empty (SAM's best of {} masks, \
                 predicted IoU {:.3}, has no pixel); add positive points on the object or a box around it",
                m.predicted_ious.len(),
                m.predicted_iou()
            )));
        }
        Ok(m)
    }

    /// The mask of affordance `name` for `prompt`, clipped to `object`:
    /// its positive points must lie on `object`, and the clipped mask must
    /// not be empty.
    pub fn affordance_mask(
        &self,
        name: &str,
        prompt: &ClickPrompt,
        object: &BitMask,
    ) -> Result<PromptedMask> {
        let what = format!("affordance '{name}'");
        prompt.check(&what, self.width, self.height)?;
        if object.dims() != (self.width, self.height) {
            let (w, h) = object.dims();
            return Err(EngineError::Input(format!(
                "{what}: the object mask is {w}x{h} but the image is {}x{}",
                self.width, self.height
            )));
        }
        check_on_object(&what, prompt, object)?;
        let mut m = self.predict(&what, prompt)?;
        m.mask = m.mask.and(object)?;
        if m.mask.is_empty() {
            return Err(EngineError::Input(format!(
                "{what}: the mask predicted from the prompts is empty on the object (SAM's best mask \
                 has {} pixel(s), none on the object); click on the part of the object it names",
                m.predicted_area
            )));
        }
        Ok(m)
    }
}

/// Every positive click of `prompt` lies on `object` (of the image's size).
fn check_on_object(what: &str, prompt: &ClickPrompt, object: &BitMask) -> Result<()> {
    let (w, h) = object.dims();
    for c in prompt.clicks.iter().filter(|c| c.positive) {
        let on_object = c.pixel(w, h).is_some_and(|(x, y)| object.get(x, y));
        if !on_object {
            return Err(EngineError::Input(format!(
                "{what}: point ({}, {}) is not on the object mask ({}); affordances are parts \
                 of the object, so click on the object (or fix the object's mask or prompts)",
                c.x,
                c.y,
                describe(object)
            )));
        }
    }
    Ok(())
}

/// "N pixels in x A..B, y C..D" for an error message.
fn describe(mask: &BitMask) -> String {
    match mask.bbox() {
        None => "it is empty".to_string(),
        Some(b) => format!(
            "{} pixels within x {}..{}, y {}..{}",
            mask.area(),
            b.x0,
            b.x1,
            b.y0,
            b.y1
        ),
    }
}

/// Where the object mask of [`segment_reference`] comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum ObjectSource {
    /// A mask given by the caller (e.g. read with [`read_mask`]).
    Mask(BitMask),
    /// SAM from this prompt.
    Prompt(ClickPrompt),
}

/// One affordance mask predicted from its prompt.
#[derive(Debug, Clone, PartialEq)]
pub struct PromptedAffordance {
    /// The affordance name.
    pub name: String,
    /// Its prompt.
    pub prompt: ClickPrompt,
    /// The mask (clipped to the object).
    pub mask: PromptedMask,
}

/// The masks [`segment_reference`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceMasks {
    /// The object mask (given or predicted).
    pub object: BitMask,
    /// The object's prompt and prediction, when it came from a prompt.
    pub object_prompted: Option<(ClickPrompt, PromptedMask)>,
    /// The affordances from prompts, in the order given.
    pub affordances: Vec<PromptedAffordance>,
}

impl ReferenceMasks {
    /// Puts the masks into `req` as [`MaskSource::Given`]: the object's when
    /// it came from a prompt, and every prompted affordance (appended after
    /// the request's own, so a name given both ways is reported as given twice).
    pub fn apply(&self, req: &mut AddRequest) {
        let given = |mask: &BitMask| MaskSource::Given {
            mask: mask.clone(),
            origin: PROMPTS_ORIGIN.to_string(),
        };
        if self.object_prompted.is_some() {
            req.mask = given(&self.object);
        }
        for a in &self.affordances {
            req.affordances.push((a.name.clone(), given(&a.mask.mask)));
        }
    }
}

/// Checks every prompt and affordance name of a [`segment_reference`] call
/// against a `width × height` image, without running SAM (so that a tool
/// can reject a bad click before loading weights): each prompt as by
/// [`ClickPrompt::check`], a given object mask's size and non-emptiness and
/// that the affordances' positive points lie on it (a predicted object mask
/// can only be checked once predicted). Affordance names must be valid keys
/// (they name files) and distinct.
pub fn check_reference_prompts(
    width: usize,
    height: usize,
    object: &ObjectSource,
    affordances: &[(String, ClickPrompt)],
) -> Result<()> {
    let (w, h) = (width, height);
    match object {
        ObjectSource::Prompt(p) => p.check("the object", w, h)?,
        ObjectSource::Mask(m) => {
            if m.dims() != (w, h) {
                let (mw, mh) = m.dims();
                return Err(EngineError::Input(format!(
                    "the object mask is {mw}x{mh} but the image is {w}x{h}"
                )));
            }
            if m.is_empty() {
                return Err(EngineError::Input(
                    "the object mask has no set pixel".to_string(),
                ));
            }
        }
    }
    for (i, (name, prompt)) in affordances.iter().enumerate() {
        if !is_valid_key(name) {
            return Err(EngineError::Input(format!(
                "affordance name {name:?}: use ASCII letters, digits, '_', '-', '.', not starting with '.'"
            )));
        }
        if affordances[..i].iter().any(|(n, _)| n == name) {
            return Err(EngineError::Input(format!(
                "affordance '{name}' has two prompts; give all its points and its box as one prompt"
            )));
        }
        let what = format!("affordance '{name}'");
        prompt.check(&what, w, h)?;
        if let ObjectSource::Mask(m) = object {
            check_on_object(&what, prompt, m)?;
        }
    }
    Ok(())
}

/// The object mask and the affordance masks of a reference image from
/// prompts (see the module docs for the rules). Everything
/// [`check_reference_prompts`] checks is checked before SAM's encoder runs.
pub fn segment_reference(
    model: &Sam,
    image: &RgbImage,
    object: &ObjectSource,
    affordances: &[(String, ClickPrompt)],
) -> Result<ReferenceMasks> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    check_reference_prompts(w, h, object, affordances)?;
    let session = PromptSession::new(model, image)?;
    let (object, object_prompted) = match object {
        ObjectSource::Mask(m) => (m.clone(), None),
        ObjectSource::Prompt(p) => {
            let m = session.object_mask(p)?;
            (m.mask.clone(), Some((p.clone(), m)))
        }
    };
    let affordances = affordances
        .iter()
        .map(|(name, prompt)| {
            Ok(PromptedAffordance {
                name: name.clone(),
                prompt: prompt.clone(),
                mask: session.affordance_mask(name, prompt, &object)?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(ReferenceMasks {
        object,
        object_prompted,
        affordances,
    })
}

/// Reads a mask image (any non-zero pixel is set) of a `width × height`
/// image; a missing or unreadable file, another size or an empty mask is an
/// error naming the file.
pub fn read_mask(path: &Path, size: (usize, usize)) -> Result<BitMask> {
    let mut problems = Problems::default();
    match load_mask(path, "mask", Some(size), &mut problems) {
        Some(m) => Ok(m),
        None => {
            let message = problems
                .into_vec()
                .into_iter()
                .map(|p| p.message)
                .collect::<Vec<_>>()
                .join("; ");
            Err(EngineError::Image {
                path: path.to_path_buf(),
                message,
            })
        }
    }
}
