// The pipeline reads photos as stored (EXIF orientation ignored: annotations are in stored-pixel
// coordinates). Browsers apply the orientation when decoding, so before decoding we set a JPEG's
// orientation tag to 1 in a copy of its bytes. Pure functions on ArrayBuffers.

/** {orientation, offset} of the EXIF orientation value in a JPEG, or null when there is none. */
export function findOrientation(buf) {
  const v = new DataView(buf);
  if (v.byteLength < 4 || v.getUint16(0) !== 0xffd8) return null;
  let p = 2;
  while (p + 4 <= v.byteLength) {
    const marker = v.getUint16(p);
    if ((marker & 0xff00) !== 0xff00) return null;
    if (marker === 0xffda || marker === 0xffd9) return null; // image data: no more metadata
    const len = v.getUint16(p + 2);
    if (marker === 0xffe1 && p + 10 <= v.byteLength && v.getUint32(p + 4) === 0x45786966 && v.getUint16(p + 8) === 0) {
      const tiff = p + 10;
      if (tiff + 8 > v.byteLength) return null;
      const little = v.getUint16(tiff) === 0x4949;
      const u16 = (o) => v.getUint16(o, little);
      const u32 = (o) => v.getUint32(o, little);
      const ifd = tiff + u32(tiff + 4);
      if (ifd + 2 > v.byteLength) return null;
      const n = u16(ifd);
      for (let i = 0; i < n; i++) {
        const e = ifd + 2 + i * 12;
        if (e + 12 > v.byteLength) return null;
        if (u16(e) === 0x0112) return { orientation: u16(e + 8), offset: e + 8, little };
      }
      return null;
    }
    p += 2 + len;
  }
  return null;
}

/** The same image bytes with orientation 1 (as stored), and the orientation it had. */
export function asStored(buf) {
  const found = findOrientation(buf);
  if (!found || found.orientation === 1) return { bytes: buf, orientation: found ? 1 : null };
  const copy = buf.slice(0);
  new DataView(copy).setUint16(found.offset, 1, found.little);
  return { bytes: copy, orientation: found.orientation };
}
