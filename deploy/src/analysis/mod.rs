//! Reading finished runs and drawing them: the chart helpers every picture is drawn with
//! ([`draw`], plotters and the DejaVu Sans font in `assets/`), learning curves (`arcrl plot`,
//! [`plot`]), a policy at work (`arcrl render`, [`render`]) and the paper's figures with their
//! numbers (`arcrl figures`, [`figures`]).

pub mod draw;
pub mod figures;
pub mod plot;
pub mod render;
