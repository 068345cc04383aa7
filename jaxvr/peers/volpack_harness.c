/* VolPack (Lacroute & Levoy 1994) shear-warp render of a 1-D-classified scalar volume, timed.
 * Built and driven by jaxvr/peers/volpack.py; not meant to be run by hand.
 *
 *   volpack_harness IN OUT
 *
 * IN (little endian): int32 nx ny nz width height repeats; float64 view[16] (row-major
 * world -> eye, VP_VIEW), window[6] (left right bottom top near far), max_ray_opacity;
 * uint16 voxels[nx*ny*nz] (x fastest; values 0..4095); float32 opacity[4096];
 * float32 colour[4096*3] (0..255 scale: DESIGN §7).
 * OUT: float64 classify_seconds, first_render_seconds, median_render_seconds;
 * uint8 rgba[height*width*4] (VolPack's image, premultiplied, rows as VolPack writes them).
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <volpack.h>

#define QMAX 4095

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static void check(vpContext *vpc, vpResult r, const char *what) {
    if (r != VP_OK) {
        fprintf(stderr, "VolPack error in %s: %s\n", what, vpGetErrorString(vpGetError(vpc)));
        exit(2);
    }
}

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc != 3) { fprintf(stderr, "usage: %s IN OUT\n", argv[0]); return 1; }
    FILE *f = fopen(argv[1], "rb");
    if (!f) { perror("open IN"); return 1; }
    int hdr[6];
    double view[16], win[6], max_op;
    if (fread(hdr, sizeof(int), 6, f) != 6 || fread(view, sizeof(double), 16, f) != 16 ||
        fread(win, sizeof(double), 6, f) != 6 || fread(&max_op, sizeof(double), 1, f) != 1) {
        fprintf(stderr, "short header\n"); return 1;
    }
    int nx = hdr[0], ny = hdr[1], nz = hdr[2], w = hdr[3], h = hdr[4], repeats = hdr[5];
    size_t nvox = (size_t)nx * ny * nz;
    unsigned short *vox = malloc(nvox * 2);
    float *opacity = malloc((QMAX + 1) * sizeof(float));
    float *colour = malloc((QMAX + 1) * 3 * sizeof(float));
    if (fread(vox, 2, nvox, f) != nvox || fread(opacity, sizeof(float), QMAX + 1, f) != QMAX + 1
        || fread(colour, sizeof(float), 3 * (QMAX + 1), f) != 3 * (QMAX + 1)) {
        fprintf(stderr, "short data\n"); return 1;
    }
    fclose(f);

    vpContext *vpc = vpCreateContext();
    check(vpc, vpSetVolumeSize(vpc, nx, ny, nz), "vpSetVolumeSize");
    /* one 2-byte field: classified by the opacity table, and the index of the colour table */
    check(vpc, vpSetVoxelSize(vpc, 2, 1, 1, 1), "vpSetVoxelSize");
    check(vpc, vpSetVoxelField(vpc, 0, 2, 0, QMAX), "vpSetVoxelField");
    check(vpc, vpSetRawVoxels(vpc, vox, (int)(nvox * 2), 2, 2 * nx, 2 * nx * ny),
          "vpSetRawVoxels");
    check(vpc, vpSetClassifierTable(vpc, 0, 0, opacity, (QMAX + 1) * sizeof(float)),
          "vpSetClassifierTable");
    check(vpc, vpSetLookupShader(vpc, 3, 1, 0, colour, 3 * (QMAX + 1) * sizeof(float), 0, NULL,
                                 0), "vpSetLookupShader");
    check(vpc, vpSetd(vpc, VP_MIN_VOXEL_OPACITY, 1e-4), "VP_MIN_VOXEL_OPACITY");
    check(vpc, vpSetd(vpc, VP_MAX_RAY_OPACITY, max_op), "VP_MAX_RAY_OPACITY");
    check(vpc, vpCurrentMatrix(vpc, VP_VIEW), "vpCurrentMatrix");
    vpMatrix4 m;
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++) m[i][j] = view[4 * i + j];
    check(vpc, vpSetMatrix(vpc, m), "vpSetMatrix");
    check(vpc, vpCurrentMatrix(vpc, VP_PROJECT), "vpCurrentMatrix");
    check(vpc, vpWindow(vpc, VP_PARALLEL, win[0], win[1], win[2], win[3], win[4], win[5]),
          "vpWindow");
    unsigned char *img = calloc((size_t)w * h * 4, 1);
    check(vpc, vpSetImage(vpc, img, w, h, w * 4, VP_RGBA), "vpSetImage");

    double t0 = now();
    check(vpc, vpClassifyVolume(vpc), "vpClassifyVolume");
    double t_classify = now() - t0;
    t0 = now();
    check(vpc, vpRenderClassifiedVolume(vpc), "vpRenderClassifiedVolume");
    double t_first = now() - t0;
    double *ts = malloc(sizeof(double) * (repeats > 0 ? repeats : 1));
    for (int k = 0; k < repeats; k++) {
        t0 = now();
        check(vpc, vpRenderClassifiedVolume(vpc), "vpRenderClassifiedVolume");
        ts[k] = now() - t0;
    }
    double med = t_first;
    if (repeats > 0) {
        qsort(ts, repeats, sizeof(double), cmp);
        med = repeats % 2 ? ts[repeats / 2] : 0.5 * (ts[repeats / 2 - 1] + ts[repeats / 2]);
    }
    FILE *o = fopen(argv[2], "wb");
    if (!o) { perror("open OUT"); return 1; }
    double times[3] = {t_classify, t_first, med};
    fwrite(times, sizeof(double), 3, o);
    fwrite(img, 1, (size_t)w * h * 4, o);
    fclose(o);
    vpDestroyContext(vpc);
    return 0;
}
