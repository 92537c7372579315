//! A 3x5 pixel font for digits: enough to number fixations without shipping a font file.

use image::{Rgb, RgbImage};

pub const WIDTH: u32 = 3;
pub const HEIGHT: u32 = 5;

/// Rows of each digit, top to bottom, three bits each (MSB = left column).
const DIGITS: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b010, 0b010, 0b010],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

/// Draws `number` centred on `centre`, each font pixel `scale` x `scale` image pixels.
pub fn draw_number(
    image: &mut RgbImage,
    number: usize,
    centre: [f32; 2],
    scale: u32,
    colour: Rgb<u8>,
) {
    let digits: Vec<u8> = number.to_string().bytes().map(|b| b - b'0').collect();
    let gap = scale;
    let total_w = digits.len() as u32 * (WIDTH * scale + gap) - gap;
    let x0 = centre[0] as i64 - total_w as i64 / 2;
    let y0 = centre[1] as i64 - (HEIGHT * scale) as i64 / 2;
    for (k, &d) in digits.iter().enumerate() {
        let dx = x0 + (k as u32 * (WIDTH * scale + gap)) as i64;
        for (row, bits) in DIGITS[d as usize].iter().enumerate() {
            for col in 0..WIDTH {
                if bits & (1 << (WIDTH - 1 - col)) == 0 {
                    continue;
                }
                for sy in 0..scale {
                    for sx in 0..scale {
                        let x = dx + (col * scale + sx) as i64;
                        let y = y0 + (row as u32 * scale + sy) as i64;
                        if x >= 0
                            && y >= 0
                            && (x as u32) < image.width()
                            && (y as u32) < image.height()
                        {
                            image.put_pixel(x as u32, y as u32, colour);
                        }
                    }
                }
            }
        }
    }
}
