/**
 * Draw at most once per animation frame with the latest data (excalidraw's throttleRAF):
 * frames arrive at the control rate, pointer moves far faster; both only mark "dirty".
 */
export function throttleRAF<T>(draw: (latest: T) => void): { (value: T): void; cancel(): void } {
  let pending: { value: T } | null = null;
  let handle: number | null = null;
  const fn = (value: T): void => {
    pending = { value };
    if (handle === null) {
      handle = requestAnimationFrame(() => {
        handle = null;
        const p = pending;
        pending = null;
        if (p !== null) draw(p.value);
      });
    }
  };
  fn.cancel = (): void => {
    if (handle !== null) cancelAnimationFrame(handle);
    handle = null;
    pending = null;
  };
  return fn;
}
