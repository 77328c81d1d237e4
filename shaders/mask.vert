#version 330
// A per-vertex flag drawn into the atlas.
in vec2 atlas_uv;
in float seam;
out float flag;
void main() {
    flag = seam;
    gl_Position = vec4(atlas_uv * 2.0 - 1.0, 0.0, 1.0);
}
