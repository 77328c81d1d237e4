#version 330
// Copies the texture (nearest texels, so unchanged pixels stay byte-identical); writes BGR
// when the output goes to OpenCV/PyAV frames.
uniform sampler2D image;
uniform bool output_bgr;
in vec2 texture_position;
out vec4 colour;
void main() {
    vec3 rgb = texture(image, texture_position).rgb;
    colour = vec4(output_bgr ? rgb.bgr : rgb, 1.0);
}
