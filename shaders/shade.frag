#version 330
// The kept texture, and the current frame over the inner face (so eyes, gaze, blinks, lips and
// teeth follow the person), times a soft light that keeps the face recognisable (the texture
// already holds the frame's own shading); or cel bands and posterised brightness for the cartoon.
// Blended here over the picture under it by the seam weight, so the nearest surface alone decides
// each pixel. Output is B, G, R, as the picture and the frames are.
uniform sampler2D atlas;
uniform sampler2D frame;
uniform sampler2D picture;  // the picture under the caricature, raw B, G, R, in frame pixels
uniform sampler2D fitted_depth_map;  // overlay: the fitted face's depth in the frame's camera
uniform bool projective;    // overlay: the frame where the fitted face shows this point, else the kept texture
uniform float depth_tolerance;  // how far behind the seen surface a point still counts as seen
uniform float no_face_depth;  // overlay: the fitted face's filtered depth past which the frame shows no face
uniform float ambient;
uniform bool outline;
in vec4 coordinates;        // atlas uv, frame uv
in vec4 weights;            // seam weight, frame weight, diffuse light, fitted depth
out vec4 colour;

const float BANDS = 3.0;
const float LEVELS = 5.0;
const vec3 LUMA = vec3(0.299, 0.587, 0.114);

void main() {
#ifdef OPAQUE
    // Compiled for the triangles whose corners all have seam weight 1: they hide the picture under
    // them wholly, and its fetch would be a third of the shader's cost.
    vec3 under = vec3(0.0);
#else
    vec3 under = texelFetch(picture, ivec2(gl_FragCoord.xy), 0).rgb;
#endif
    float seam_weight = weights.x;
    if (outline) {
        colour = vec4(mix(under, vec3(0.05), seam_weight), 1.0);
        return;
    }
    vec3 kept = texture(atlas, coordinates.xy).rgb;
    float frame_weight = weights.y;
    if (projective) {
        // Skin the exaggeration uncovers (behind a nose made smaller, say) is hidden in the frame by what
        // stands in front of it there: the kept texture shows it instead, fading in with the depth by
        // which it is hidden. A point drawn within a pixel of where the frame shows it stays the frame's:
        // unexaggerated, each point is its own pixel whatever a half-size depth says at an outline.
        // About the eyes and mouth the test is left out (the third weight): the fitted lids and lips
        // stand a little off the person's, and the frame shows its own teeth, mouth and eyes.
        vec2 frame_size = vec2(textureSize(frame, 0));
        vec2 moved = coordinates.zw * frame_size - gl_FragCoord.xy;
        float seen = texture(fitted_depth_map, coordinates.zw).r;
        float hidden = smoothstep(depth_tolerance, 2.0 * depth_tolerance, weights.w - seen);
        float uncovered = weights.z * hidden * step(1.0, dot(moved, moved));
        frame_weight *= 1.0 - uncovered;
#ifndef OPAQUE
        // What the frame hides, drawn where the frame shows no face at all, is the side of the head
        // that the exaggeration brought into view past the face's silhouette in the frame: neither the
        // frame nor the kept texture (which saw it edge-on) holds the face's colour there, so it is
        // left out and the frame moved round the face shows. Only in this build, which the renderer
        // gives the triangles the frame sees from behind: a discard in the opaque one would cost
        // llvmpipe its early depth test over the whole face (2 ms a frame at 640 × 480). Only for what
        // the frame hides, so most fragments skip the look-up (whose level a branch must name).
        if (uncovered > 0.0 && textureLod(fitted_depth_map, gl_FragCoord.xy / frame_size, 0.0).r > no_face_depth) discard;
#endif
    }
    vec3 base = mix(kept, texture(frame, coordinates.zw).rgb, frame_weight);
    float diffuse = projective ? 1.0 : weights.z;
#ifdef CARTOON
    // A build of its own rather than a branch: llvmpipe would run these lines for every style.
    diffuse = ceil(diffuse * BANDS) / BANDS;  // the band facing the light keeps its colour
    // Posterise brightness only, keeping each texel's hue (per-channel steps shift hues).
    float luma = max(dot(base, LUMA), 1e-3);
    base *= (floor(luma * LEVELS) + 0.5) / LEVELS / luma;
#endif
    vec3 lit = base * (ambient + (1.0 - ambient) * diffuse);
    colour = vec4(mix(under, lit.bgr, seam_weight), 1.0);
}
