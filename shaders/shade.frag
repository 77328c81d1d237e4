#version 330
// Texture times a soft light that keeps the face recognisable (the texture already holds the
// frame's own shading), or cel bands and flat colours for the cartoon style.
uniform sampler2D atlas;
uniform vec3 light_direction;  // camera space, towards the light
uniform float ambient;
uniform bool cartoon;
uniform bool outline;
uniform bool output_bgr;
in vec3 camera_normal;
in vec2 texture_position;
in float seam_weight;
out vec4 colour;

const float BANDS = 3.0;
const float LEVELS = 6.0;

void main() {
    if (outline) {
        colour = vec4(0.05, 0.05, 0.05, seam_weight);
        return;
    }
    vec3 base = texture(atlas, texture_position).rgb;
    float diffuse = max(dot(normalize(camera_normal), normalize(light_direction)), 0.0);
    if (cartoon) {
        diffuse = ceil(diffuse * BANDS) / BANDS;  // the band facing the light keeps its colour
        base = (floor(base * LEVELS) + 0.5) / LEVELS;
    }
    vec3 lit = base * (ambient + (1.0 - ambient) * diffuse);
    colour = vec4(output_bgr ? lit.bgr : lit, seam_weight);
}
