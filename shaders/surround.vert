#version 330
// The frame around the face, moved: a grid in frame pixels whose vertices the caricature's
// displacement has moved (falling to zero at the grid's border), each coloured from the frame at
// where it was, as a liquify warp does. Image order, as the other passes (shaders/README.md).
uniform vec2 frame_size;     // width, height in pixels
in vec2 position;            // the moved vertex, pixels (x, row)
in vec2 frame_uv;            // where it was, [0, 1] of the frame
out vec2 uv;
void main() {
    uv = frame_uv;
    gl_Position = vec4(2.0 * position / frame_size - 1.0, 0.0, 1.0);
}
