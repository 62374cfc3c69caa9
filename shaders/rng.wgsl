// PCG32 of src/rng.rs (32-bit state, RXS-M-XS output), state kept in the SoA state buffer.

struct Pcg {
    state: u32,
    inc: u32,
}

fn pcg_draw(r: ptr<function, Pcg>) -> u32 {
    let old = (*r).state;
    (*r).state = old * 747796405u + (*r).inc;
    let word = ((old >> ((old >> 28u) + 4u)) ^ old) * 277803737u;
    return (word >> 22u) ^ word;
}

fn pcg_uniform(r: ptr<function, Pcg>) -> f32 {
    return f32(pcg_draw(r) >> 8u) * (1.0f / 16777216.0f);
}

fn pcg_symmetric(r: ptr<function, Pcg>) -> f32 {
    return 2.0 * pcg_uniform(r) - 1.0;
}
