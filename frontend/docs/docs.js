// Starts Swagger UI on the server's own OpenAPI document. Served with the vendored
// swagger-ui-dist (frontend/vendor/), as an external script: the server's content security
// policy allows no inline script, and the clinic reaches no CDN.
window.addEventListener("DOMContentLoaded", () => {
  window.ui = window.SwaggerUIBundle({
    url: "/openapi.json",
    dom_id: "#swagger-ui",
    deepLinking: true,
    presets: [window.SwaggerUIBundle.presets.apis],
    layout: "BaseLayout",
  });
});
