import { defineConfig } from "vite";

// Served by FastAPI under /app/; the dev server proxies the API and the socket.
export default defineConfig({
  base: "/app/",
  build: {
    outDir: "dist",
    emptyOutDir: true,
    sourcemap: true,
    // The experimenter dashboard is a second page of the same build (served at /admin).
    rollupOptions: { input: { main: "index.html", admin: "admin.html" } },
  },
  server: {
    proxy: {
      "/api": "http://127.0.0.1:8000",
      "/p": "http://127.0.0.1:8000",
      "/ws": { target: "ws://127.0.0.1:8000", ws: true },
    },
  },
});
