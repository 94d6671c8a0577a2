//! 2D embedding pictures (PNG and SVG).
