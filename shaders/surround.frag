#version 330
// The frame's colour where the grid's point was; written raw B, G, R, as the picture is.
uniform sampler2D frame;
in vec2 uv;
out vec4 colour;
void main() {
    colour = vec4(texture(frame, uv).bgr, 1.0);
}
