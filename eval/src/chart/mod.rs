//! A grouped bar chart drawn straight into an RGB image (`tog report
//! --chart`): one group of bars per category (a subsplit), one bar per
//! series (a framework), values in percent.
//!
//! Drawn with the `image` crate and the built-in bitmap font of [`font`]
//! rather than a plotting library: plotters' text needs a font loaded from
//! the system (fontconfig/FreeType) or a bundled TrueType file, and the
//! static `tog` binary must run on a robot PC with neither. A bar chart is
//! rectangles, lines and short labels, which this does exactly.

pub mod font;

use image::{Rgb, RgbImage};

use font::{draw_text, text_height, text_width};

/// One series: a label for the legend and a value per category (percent,
/// 0–100; `None` = not recorded, drawn as `N/R` without a bar).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Value per category, in the chart's category order.
    pub values: Vec<Option<f64>>,
}

/// Series colours (cycled when there are more series).
pub const PALETTE: [Rgb<u8>; 8] = [
    Rgb([31, 119, 180]),
    Rgb([255, 127, 14]),
    Rgb([44, 160, 44]),
    Rgb([214, 39, 40]),
    Rgb([148, 103, 189]),
    Rgb([140, 86, 75]),
    Rgb([227, 119, 194]),
    Rgb([127, 127, 127]),
];

const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
const GRID: Rgb<u8> = Rgb([220, 220, 220]);
const BAR_W: u32 = 34;
const BAR_GAP: u32 = 4;
const GROUP_GAP: u32 = 28;
const PLOT_H: u32 = 300;
const LEFT: u32 = 64;
const RIGHT: u32 = 24;
const TOP: u32 = 56;

/// The colour of series `i`.
pub fn series_colour(i: usize) -> Rgb<u8> {
    PALETTE[i % PALETTE.len()]
}

fn fill(img: &mut RgbImage, x0: u32, y0: u32, x1: u32, y1: u32, c: Rgb<u8>) {
    for y in y0..y1.min(img.height()) {
        for x in x0..x1.min(img.width()) {
            img.put_pixel(x, y, c);
        }
    }
}

/// Bar height in pixels of `value` percent (clamped to 0–100).
pub fn bar_height(value: f64) -> u32 {
    (value.clamp(0.0, 100.0) / 100.0 * f64::from(PLOT_H)).round() as u32
}

/// Draws the chart: `title` on top, a 0–100 % axis with grid lines every
/// 20, each category's bars with their value above, category names below
/// and a legend under the plot. Its size follows from the counts.
pub fn bar_chart(title: &str, categories: &[String], series: &[Series]) -> RgbImage {
    let n = series.len().max(1) as u32;
    let group_w = n * BAR_W + (n - 1) * BAR_GAP;
    let plot_w = categories.len().max(1) as u32 * (group_w + GROUP_GAP) + GROUP_GAP;
    let legend_rows = series.len() as u32 + 1;
    let legend_w = series
        .iter()
        .map(|s| 24 + text_width(&s.label, 2))
        .chain([text_width("N/R: NOT RECORDED", 2)])
        .max()
        .unwrap_or(0);
    let width = (LEFT + plot_w + RIGHT)
        .max(LEFT + text_width(title, 2) + RIGHT)
        .max(LEFT + legend_w + RIGHT);
    let base_y = TOP + PLOT_H;
    let height = base_y + 44 + legend_rows * 22 + 12;
    let mut img = RgbImage::from_pixel(width, height, WHITE);

    draw_text(&mut img, i64::from(LEFT), 16, title, 2, BLACK);
    // Grid and the y axis labels.
    for tick in (0..=100).step_by(20) {
        let y = base_y - bar_height(f64::from(tick));
        fill(&mut img, LEFT, y, LEFT + plot_w, y + 1, GRID);
        let label = tick.to_string();
        let x = LEFT as i64 - 8 - i64::from(text_width(&label, 2));
        draw_text(&mut img, x, i64::from(y) - 7, &label, 2, BLACK);
    }
    // Bars.
    for (g, category) in categories.iter().enumerate() {
        let gx = LEFT + GROUP_GAP + g as u32 * (group_w + GROUP_GAP);
        for (i, s) in series.iter().enumerate() {
            let x = gx + i as u32 * (BAR_W + BAR_GAP);
            let centre = |w: u32| i64::from(x) + (i64::from(BAR_W) - i64::from(w)) / 2;
            match s.values.get(g).copied().flatten() {
                Some(v) => {
                    let h = bar_height(v);
                    fill(&mut img, x, base_y - h, x + BAR_W, base_y, series_colour(i));
                    let label = format!("{v:.1}");
                    let y = i64::from(base_y - h) - 10;
                    draw_text(&mut img, centre(text_width(&label, 1)), y, &label, 1, BLACK);
                }
                None => {
                    let w = text_width("N/R", 1);
                    draw_text(&mut img, centre(w), i64::from(base_y) - 10, "N/R", 1, BLACK);
                }
            }
        }
        let scale = if text_width(category, 2) <= group_w + GROUP_GAP {
            2
        } else {
            1
        };
        let cx = i64::from(gx) + (i64::from(group_w) - i64::from(text_width(category, scale))) / 2;
        draw_text(&mut img, cx, i64::from(base_y) + 10, category, scale, BLACK);
    }
    // Axes.
    fill(&mut img, LEFT, TOP - 8, LEFT + 1, base_y + 1, BLACK);
    fill(&mut img, LEFT, base_y, LEFT + plot_w, base_y + 1, BLACK);
    // Legend.
    let mut y = base_y + 44;
    for (i, s) in series.iter().enumerate() {
        fill(&mut img, LEFT, y, LEFT + 14, y + 14, series_colour(i));
        draw_text(
            &mut img,
            i64::from(LEFT) + 24,
            i64::from(y),
            &s.label,
            2,
            BLACK,
        );
        y += 22;
    }
    draw_text(
        &mut img,
        i64::from(LEFT),
        i64::from(y),
        "N/R: NOT RECORDED",
        2,
        BLACK,
    );
    debug_assert!(y + text_height(2) <= height);
    img
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// Pixels of `colour` in column `x`.
    fn column_count(img: &RgbImage, x: u32, colour: Rgb<u8>) -> u32 {
        (0..img.height())
            .filter(|&y| *img.get_pixel(x, y) == colour)
            .count() as u32
    }

    #[test]
    fn bars_are_as_tall_as_their_values_and_missing_ones_are_not_drawn() {
        let cats = vec!["ALL".to_string(), "KC-KSC".to_string()];
        let series = vec![
            Series {
                label: "binary-tog".into(),
                values: vec![Some(50.0), Some(100.0)],
            },
            Series {
                label: "standard-tog".into(),
                values: vec![Some(25.0), None],
            },
        ];
        let img = bar_chart("TOG ACCURACY (%)", &cats, &series);
        let group_w = 2 * BAR_W + BAR_GAP;
        let bar_x = |g: u32, i: u32| {
            LEFT + GROUP_GAP + g * (group_w + GROUP_GAP) + i * (BAR_W + BAR_GAP) + BAR_W / 2
        };
        let (c0, c1) = (series_colour(0), series_colour(1));
        // The legend's swatches lie left of every bar, so a bar's column
        // holds only the bar's own pixels of its colour.
        assert_eq!(column_count(&img, bar_x(0, 0), c0), bar_height(50.0));
        assert_eq!(column_count(&img, bar_x(1, 0), c0), PLOT_H);
        assert_eq!(column_count(&img, bar_x(0, 1), c1), PLOT_H / 4);
        assert_eq!(column_count(&img, bar_x(1, 1), c1), 0);
        assert!(img.width() >= LEFT + 2 * (group_w + GROUP_GAP));
        assert!(img.height() > PLOT_H);
    }

    #[test]
    fn an_empty_chart_is_still_an_image() {
        let img = bar_chart("EMPTY", &[], &[]);
        assert!(img.width() > 0 && img.height() > PLOT_H);
    }
}
