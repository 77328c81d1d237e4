#version 330
// A full-frame quad from two triangles of a fixed strip; texture rows in image order.
in vec2 corner;
out vec2 texture_position;
void main() {
    texture_position = corner * 0.5 + 0.5;
    gl_Position = vec4(corner, 0.999, 1.0);
}
